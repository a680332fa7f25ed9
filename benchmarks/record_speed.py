"""Demo recording speed in frames/s (medians over episodes).

1. ``synthetic``: the recorder alone (no simulation, no rendering) at the chosen image size with
   three cameras: ``add_frame`` rate, save rate (PNG + video encode + parquet + MCAP), and both
   together, per video codec.
2. ``demos``: ``record_demos`` of a real task's scripted expert with rendering of the three cameras:
   rollout rate (physics + IK + rendering + buffering) and end-to-end rate including saving.

Run: ``MUJOCO_GL=egl HF_HUB_OFFLINE=1 python benchmarks/record_speed.py [--size 224] [--frames 60]
[--episodes 3] [--task color_block_sorting] [--codecs libsvtav1,h264] [--skip-demos]``
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from collection import DatasetSchema, EpisodeAnnotation, RecordedFrame, Recorder  # noqa: E402

CAMERAS = ("head", "left_wrist", "right_wrist")


def synthetic_schema(size: int) -> DatasetSchema:
    # Sizes of the real ALOHA scene: 39 state entries, 16 actuators, ~100 physics-state numbers.
    return DatasetSchema(
        robot="aloha", fps=30, cameras=CAMERAS, image_size=(size, size),
        state_names=tuple(f"s{i}" for i in range(39)), joint_target_names=tuple(f"j{i}" for i in range(16)),
        physics_state_dim=100, dof_mask=(True,) * 20 + (False,) * 6,
    )


def synthetic_frame(i: int, size: int, rng: np.random.Generator) -> RecordedFrame:
    # A moving gradient plus noise: compresses like a rendered scene, not like a flat colour.
    ramp = (np.add.outer(np.arange(size), np.arange(size)) + 4 * i) % 256
    images = {
        c: np.clip(ramp[..., None] + rng.integers(0, 8, (size, size, 3)) + 40 * k, 0, 255).astype(np.uint8)
        for k, c in enumerate(CAMERAS)
    }
    return RecordedFrame(
        state=rng.standard_normal(39).astype(np.float32), action=rng.standard_normal(26).astype(np.float32),
        joint_targets=rng.standard_normal(16).astype(np.float32), physics_state=rng.standard_normal(100),
        time=i / 30, images=images,
        ee_poses={"left": (np.zeros(3), np.array([1.0, 0, 0, 0])), "right": (np.zeros(3), np.array([1.0, 0, 0, 0]))},
    )


def bench_synthetic(size: int, frames: int, episodes: int, codec: str) -> dict:
    rng = np.random.default_rng(0)
    pool = [synthetic_frame(i, size, rng) for i in range(frames)]  # built up front: not what we time
    add, save, total = [], [], []
    with tempfile.TemporaryDirectory() as tmp, Recorder(Path(tmp) / "ds", synthetic_schema(size), vcodec=codec) as rec:
        for _ in range(episodes):
            t0 = time.perf_counter()
            rec.start_episode("benchmark")
            for f in pool:
                rec.add_frame(f)
            t1 = time.perf_counter()
            rec.save_episode(EpisodeAnnotation("bench", "aloha", "scripted", "benchmark"))
            t2 = time.perf_counter()
            add.append(frames / (t1 - t0))
            save.append(frames / (t2 - t1))
            total.append(frames / (t2 - t0))
    return {"add_frame": statistics.median(add), "save": statistics.median(save), "total": statistics.median(total)}


def bench_demos(task: str, size: int, frames: int, episodes: int, codec: str) -> dict:
    importlib.import_module(f"sim.tasks.{task}")  # registers the task
    from collection import record_demos

    with tempfile.TemporaryDirectory() as tmp:
        s = record_demos(task, "aloha", episodes, Path(tmp), image_size=(size, size), progress=False,
                         max_frames=frames, vcodec=codec)
    eps = s["episodes"][1:] or s["episodes"]  # the first episode pays for EGL and lerobot start-up
    return {
        "rollout": statistics.median(e["frames"] / e["record_seconds"] for e in eps),
        "save": statistics.median(e["frames"] / e["save_seconds"] for e in eps),
        "end_to_end": s["frames_per_second"],
        "frames": s["frames"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--frames", type=int, default=60, help="frames per episode")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--task", default="color_block_sorting")
    p.add_argument("--codecs", default="libsvtav1,h264")
    p.add_argument("--skip-demos", action="store_true")
    a = p.parse_args()
    codecs = a.codecs.split(",")
    print(f"# {a.episodes} episodes x {a.frames} frames, 3 cameras at {a.size}x{a.size}, {os.cpu_count()} CPUs")
    for codec in codecs:
        r = bench_synthetic(a.size, a.frames, a.episodes, codec)
        print(f"synthetic {codec:10s} add_frame {r['add_frame']:9.0f} frames/s | save {r['save']:6.1f} frames/s "
              f"| record+save {r['total']:6.1f} frames/s")
    if not a.skip_demos:
        r = bench_demos(a.task, a.size, a.frames, a.episodes, codecs[0])
        print(f"demos {a.task} ({codecs[0]}): rollout+render {r['rollout']:.1f} frames/s "
              f"| save {r['save']:.1f} frames/s | end to end {r['end_to_end']:.1f} frames/s "
              f"({r['frames']} frames incl. start-up)")


if __name__ == "__main__":
    main()
