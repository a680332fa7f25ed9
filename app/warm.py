"""Imports that take seconds, done when the server starts, before its live loop runs and its page is
served, one module at a time under a lock.

Why before: an import holds the GIL for long stretches the control loop cannot interrupt (torch's
extension set-up ~0.37 s, lerobot's ~0.35 s, measured with a 1 ms ticker thread), and a loop that
shares the process then misses its ticks. Imported in the background, they cost a recording started
in the server's first seconds 8-12 overruns (``benchmarks/studio_save.py``). Imported first, the
server comes up that much later, once, and never stutters for them.

The lock: two threads importing torchvision at once can fail (its package imports itself in a
circle, and the second thread sees it half-initialised: "cannot import name 'InterpolationMode' from
partially initialized module 'torchvision.transforms'").
"""

from __future__ import annotations

import importlib
import sys
import threading
import time
import traceback

from sim.env_defaults import freeze_imports

# What the Train / Rollouts / Ask tabs need, then lerobot for the Data tab (it reads each dataset's
# metadata and decodes episodes for review; recording itself imports lerobot only in the save
# process, ``collection.save_process``). The model code brings torch and transformers (~6 s here),
# lerobot another ~1 s on top.
WARM_MODULES = (
    "plotly.graph_objects",
    "app.panels.ask",
    "app.panels.rollouts",
    "policy.config",
    "policy.inference.checkpoint_files",
    "lerobot.datasets.lerobot_dataset",
)
_lock = threading.Lock()
_import = importlib.import_module


def import_heavy(*names: str) -> None:
    """Import ``names``, each once no other thread is importing one of these heavy modules."""
    for name in names:
        with _lock:
            _import(name)


def warm_up(progress: bool = False) -> float:
    """Import :data:`WARM_MODULES` now (a progress bar on stderr with ``progress``), then collect
    once and freeze what is left; returns the seconds it took. A failure is printed, not raised: the
    tab that needs the module reports it when opened.

    The freeze (``sim.env_defaults.freeze_imports``): a full collection then scans only what was made
    since, 4-9 ms in the running studio instead of ~285 ms."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    names = [n for n in WARM_MODULES if n not in sys.modules]
    with tqdm(names, desc="loading libraries", unit="module", disable=not progress or not names, leave=False) as bar:
        for name in bar:
            bar.set_postfix_str(name.split(".")[0])
            try:
                import_heavy(name)
            except Exception:  # noqa: BLE001
                traceback.print_exc()
    freeze_imports()
    return time.perf_counter() - t0
