"""Test-wide settings: offscreen rendering, no hub access, one compute thread per process (2-core CI)."""

import os

from sim.env_defaults import configure_environment

configure_environment()  # what every entry point sets first (MUJOCO_GL, HF_HUB_OFFLINE, ...)
# Tiny models gain nothing from a second thread, and a busy second core stalls every op (~8 ms each).
os.environ.setdefault("OMP_NUM_THREADS", "1")

# Every LeRobotDataset load writes an Arrow cache; keep it out of the user's home.
import tempfile  # noqa: E402

os.environ.setdefault("HF_DATASETS_CACHE", tempfile.mkdtemp(prefix="wall_hf_datasets_"))
