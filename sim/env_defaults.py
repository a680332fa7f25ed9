"""The process environment every Wall Studio entry point runs with, set in one place.

Each entry point (the ``wall-studio`` CLI, ``python -m policy.train``, ``python -m policy.train.baseline``,
the processes the studio spawns, the benchmarks) calls :func:`configure_environment` first, before
anything imports mujoco, huggingface_hub or tokenizers: they read these variables once, when first
imported. Values already set in the environment win (``setdefault``), so a user can still choose,
say, ``MUJOCO_GL=osmesa``. Library modules never set them at import time.

This module imports nothing heavy (``sim``'s package exports load lazily), so importing it does not
import mujoco.
"""

from __future__ import annotations

import gc
import os
import warnings
from collections.abc import Mapping

DEFAULTS = {
    "MUJOCO_GL": "egl",  # offscreen rendering (EGL works headless); picked when mujoco is first imported
    "HF_HUB_OFFLINE": "1",  # this studio never downloads at run time: local datasets must not reach for the hub
    "TOKENIZERS_PARALLELISM": "false",  # no fork warnings from tokenizers' thread pool under DataLoader workers
    # lerobot's per-episode parquet writes and dataset loads run ``datasets.map``: its "Map" bars would add
    # several lines per episode to `demos` and the studio log, which promise one line per episode.
    "HF_DATASETS_DISABLE_PROGRESS_BARS": "1",
    # numpy's BLAS (the IK's least squares): scenes over ~64 DoF (flex ropes, granular pours) make OpenBLAS
    # go multi-threaded, 4-5x slower per control tick on a 2-core machine. torch keeps its own threads.
    "OPENBLAS_NUM_THREADS": "1",
}
# Render workers (one process per core) run single-threaded: more threads each would only fight each other.
# LP_NUM_THREADS=0 has Mesa's software rasteriser (llvmpipe) draw on the calling thread instead of handing
# each draw to a thread per core. On this 2-core machine that is ~20% less CPU a frame (one process stepping
# the sim and drawing the three 224² cameras: 37.5 -> 30.2 ms) and the same pixels; two such processes at
# once drew 72.7 frames/s against 56.0 (`benchmarks/record_speed.py` prints the bare render both ways).
WORKER_DEFAULTS = {"OMP_NUM_THREADS": "1", "LP_NUM_THREADS": "0"}


def configure_environment(*, render_worker: bool = False) -> None:
    """Set :data:`DEFAULTS` (and, in a render worker process, :data:`WORKER_DEFAULTS`) where unset. Idempotent."""
    for key, value in (DEFAULTS | (WORKER_DEFAULTS if render_worker else {})).items():
        os.environ.setdefault(key, value)
    # lerobot's SuppressProgressBars turns datasets' bars back on when it exits (which would bring the "Map"
    # bars back); with the variable set, datasets refuses and warns each time instead: silence that warning.
    warnings.filterwarnings("ignore", message="Cannot enable progress bars", category=UserWarning)


def child_environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with :data:`DEFAULTS` where unset: the environment
    for a child process, so it has them from its first import on (``python -m policy.train`` imports
    ``policy`` before its own entry point runs)."""
    return {**DEFAULTS, **(os.environ if base is None else base)}


def freeze_imports() -> None:
    """Collect once, then leave every object alive now out of the garbage collector's full scans
    (``gc.freeze``). An entry point calls it after its heavy imports: torch, transformers and lerobot
    leave ~450k objects that live as long as the process, and every full collection scanned them all
    again, ~285 ms here holding the GIL (the studio's live loop missed 9 ticks behind one; a
    recording process spent ~5% of its CPU on them)."""
    gc.collect()
    gc.freeze()
