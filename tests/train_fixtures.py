"""A tiny recorded dataset shared by the trainer and job tests (recorded once per test session)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

DATASET = "aloha_block_sorting"
_cache: dict[str, Path] = {}


def tiny_dataset(base: Path, frames: int = 16, episodes: int = 1) -> Path:
    """``base/<data>/aloha_block_sorting``: scripted demos, 32x32 cameras, 10 fps (1 s chunks = 10 frames)."""
    key = f"{frames}x{episodes}"
    if key not in _cache:
        from collection import record_demos

        root = base / f"data_{key}"
        record_demos(
            task="block_sorting",
            robot="aloha",
            episodes=episodes,
            root=root,
            image_size=(32, 32),
            max_frames=frames,
            progress=False,
            fps=10,
        )
        _cache[key] = root / DATASET
    return _cache[key]


def copy_dataset(src: Path, data_dir: Path) -> Path:
    data_dir.mkdir(parents=True, exist_ok=True)
    dst = data_dir / src.name
    if not dst.exists():
        shutil.copytree(src, dst)
    return dst


def subprocess_env() -> dict[str, str]:
    """Child processes get one thread each: on a shared 2-core machine OpenMP spinning costs ~10x."""
    repo = str(Path(__file__).resolve().parent.parent)
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": repo, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
