"""Test-wide settings: offscreen rendering, no hub access, one compute thread per process (2-core CI)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# Tiny models gain nothing from a second thread, and a busy second core stalls every op (~8 ms each).
os.environ.setdefault("OMP_NUM_THREADS", "1")

# Every LeRobotDataset load writes an Arrow cache; keep it out of the user's home.
import tempfile  # noqa: E402

os.environ.setdefault("HF_DATASETS_CACHE", tempfile.mkdtemp(prefix="wall_hf_datasets_"))
