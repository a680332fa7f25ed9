"""What a background save costs the studio's control loop, by where the save runs.

A 30 Hz ``SimLoop`` steps teleop-like targets (both arms on slow circles) on the studio's task, as
the studio's control thread does, in three phases of the same run:

1. ``idle``: nothing else runs;
2. ``save here``: a recorder in this process saves ``--episodes`` pre-rolled episodes whose images
   a render pool draws (the studio's background save today: lerobot's ``add_frame``, its streaming
   encoder threads and statistics run under this process's GIL; the render processes at nice 15);
3. ``save in a child``: the same save in a spawned process of its own.

It prints, per phase, the loop's tick p50 / p99 / max, its overruns (ticks that started more than a
period late) and the save's frames/s. Phase 3 against phase 2 is what moving the save's Python out
of the studio process would buy: in phase 3 the save still takes the same cores (its render
processes at nice 15 included), but no longer this process's GIL.

Measured here (2 cores, defaults): tick p99 4.0 ms idle, 16.9 ms with the save here (max 28.5),
6.5 ms with it in a child (max 8.2); no overruns in any phase (this tick is lighter than the
studio's, which also publishes the scene and serves the page).

Run: ``MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/save_gil.py [--frames 300]
[--episodes 2] [--size 224] [--idle 10]``
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sim.env_defaults import configure_environment  # noqa: E402

configure_environment()

TASK = "color_block_sorting"


class _Saver:
    """Pre-rolled episodes and a warm render pool; ``save()`` saves them all, returns frames/s."""

    def __init__(self, size: int, frames: int, episodes: int) -> None:
        from record_speed import rollout

        from app.live import SAVE_NICE
        from collection import Recorder
        from collection.render_pool import RenderPool, Scene

        self.size = size
        self.rolled = [rollout(TASK, size, frames, seed) for seed in range(episodes)]
        self.pool = RenderPool(nice=SAVE_NICE)
        self.pool.warm_up(Scene("aloha", TASK, 0, (size, size)))
        self.tmp = tempfile.TemporaryDirectory()
        # Open, as the studio's is by the time a save runs (lerobot imported, the dataset created).
        self.rec = Recorder(Path(self.tmp.name) / "ds", self.rolled[0][0], vcodec="h264")

    def save(self) -> float:
        from record_speed import save_rolled

        t0 = time.perf_counter()
        n = sum(saved.num_frames for saved in save_rolled(self.rec, self.pool, TASK, self.size, self.rolled))
        return n / (time.perf_counter() - t0)

    def close(self) -> None:
        self.rec.close()
        self.pool.close()
        self.tmp.cleanup()


def _child(size: int, frames: int, episodes: int, ready, go, out) -> None:
    saver = _Saver(size, frames, episodes)
    ready.set()
    go.wait()
    out.put(saver.save())
    saver.close()


class _Teleop:
    """The control tick: both arm targets on 3 cm circles, 4 s a turn, and the state a recording keeps."""

    def __init__(self, size: int) -> None:
        from app.live import hold_target
        from sim.env import make_env

        self.env = make_env("aloha", TASK, seed=0, image_size=(size, size))
        view = self.env.view
        current = {arm: view.ee_pose_base(arm) for arm in ("left", "right")}
        self.target = hold_target(current, gripper=1.0, lift=0.0, head=(0.0, 0.0))
        self.start = {arm: current[arm][0].copy() for arm in current}
        self.k = 0
        self.durations: list[float] = []

    def tick(self) -> None:
        t0 = time.perf_counter()
        self._step()
        self.durations.append(time.perf_counter() - t0)

    def _step(self) -> None:
        phase = 2 * math.pi * self.k / 120
        self.k += 1
        for arm, p in self.start.items():
            self.target.arms[arm].pos = p + 0.03 * np.array([math.cos(phase) - 1, math.sin(phase), 0.0])
        self.env.step_targets(self.target)
        self.env.physics_state()


def _measure(loop, teleop: _Teleop, work) -> dict:
    """The loop's figures while ``work()`` runs (it returns the save's frames/s, or None)."""
    first, overruns = len(teleop.durations), loop.overruns
    fps = work()
    if _errors:
        raise SystemExit(f"the control tick failed: {type(_errors[0]).__name__}: {_errors[0]}")
    ms = np.array(teleop.durations[first:]) * 1e3
    out = {"ticks": ms.size, "overruns": loop.overruns - overruns}
    out.update({f"tick_{q}_ms": round(float(np.percentile(ms, q)), 1) for q in (50, 99)})
    out["tick_max_ms"] = round(float(ms.max()), 1)
    if fps is not None:
        out["save_fps"] = round(fps, 1)
    return out


_errors: list[BaseException] = []  # from the control tick (the loop thread survives them)


def run(args) -> dict:
    from app.live import SimLoop, favour_interactive_threads

    favour_interactive_threads()
    ctx = multiprocessing.get_context("spawn")
    ready, go, out = ctx.Event(), ctx.Event(), ctx.Queue()
    # not a daemon: the child starts render processes of its own
    child = ctx.Process(target=_child, args=(args.size, args.frames, args.episodes, ready, go, out))
    child.start()
    print("rolling out episodes and warming the render pools ...", flush=True)
    saver = _Saver(args.size, args.frames, args.episodes)
    if not ready.wait(600):
        raise SystemExit(f"the child process did not get ready (exit code {child.exitcode})")
    teleop = _Teleop(args.size)
    loop = SimLoop(teleop.tick, fps=30, on_error=_errors.append)
    loop.start()
    results = {}
    try:
        time.sleep(2.0)  # the loop settles
        print("phase idle ...", flush=True)
        results["idle"] = _measure(loop, teleop, lambda: time.sleep(args.idle))
        print("phase save here ...", flush=True)
        results["save here"] = _measure(loop, teleop, saver.save)
        print("phase save in a child ...", flush=True)
        go.set()
        results["save in a child"] = _measure(loop, teleop, lambda: out.get(timeout=1800))
    finally:
        loop.stop()
        saver.close()
        child.join(60)
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="frames per episode")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--idle", type=float, default=10.0, help="seconds of the idle phase")
    for phase, figures in run(ap.parse_args()).items():
        print(f"{phase:16s} " + "  ".join(f"{k} {v}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
