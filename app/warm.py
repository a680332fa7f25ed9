"""Imports that take seconds: done in the background when the server starts, one module at a time
under a lock that every other importer of them takes too.

Two threads importing torchvision at once can fail: its package imports itself in a circle, and the
second thread sees it half-initialised ("cannot import name 'InterpolationMode' from partially
initialized module 'torchvision.transforms'"). Seen in ``benchmarks/studio_save.py``: the first
recording opened its dataset (lerobot imports torchvision) while the warm-up imported the model
code (transformers imports it too), and the recording failed to start.
"""

from __future__ import annotations

import importlib
import threading
import traceback

# What the Train / Rollouts / Ask tabs need, then lerobot for the Data tab (it reads each dataset's
# metadata and decodes episodes for review; recording itself imports lerobot only in the save
# process, ``collection.save_process``). Importing lerobot takes ~5 s and stutters the live scene
# while it runs: better at start-up than when the Data tab is first opened.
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


def warm_up() -> None:
    """Import :data:`WARM_MODULES` (run on a background thread); a failure is printed, not raised:
    the tab that needs the module reports it when opened."""
    for name in WARM_MODULES:
        try:
            import_heavy(name)
        except Exception:  # noqa: BLE001
            traceback.print_exc()
