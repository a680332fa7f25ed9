"""What a background save costs the studio's control loop, by where the save runs.

A 30 Hz ``SimLoop`` steps teleop-like targets (both arms on slow circles) on the studio's task, as
the studio's control thread does, in three phases of the same run:

1. ``idle``: nothing else runs;
2. ``save here``: a ``collection.Recorder`` in this process saves ``--episodes`` pre-rolled
   episodes whose images a render pool draws (the studio's background save before the save
   process: lerobot's ``add_frame``, its streaming encoder threads and statistics ran under this
   process's GIL; the render processes at nice 15);
3. ``save process``: the studio's save today, ``collection.save_process``: the frames are recorded
   here and handed over through the pending folder, and lerobot, the encoders and the render pool
   run in the save process at nice 15.

Each saver first saves one 30-frame episode (lerobot's first-save costs), and the phases wait for
nothing but the save. It prints, per phase, the loop's tick p50 / p99 / max, its overruns (ticks
that started more than a period late) and the save's frames/s. Phase 3 against phase 2 is what
moving the save's Python out of the studio process bought: the save takes the same cores, but no
longer this process's GIL.

Run: ``MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/save_gil.py [--frames 300]
[--episodes 2] [--size 224] [--idle 10]``
"""

from __future__ import annotations

import argparse
import math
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
    """Pre-rolled episodes, saved here (``where="here"``) or by a save process (``"process"``), both
    warm: ``save()`` saves them all and returns frames/s."""

    def __init__(self, rolled: list, size: int, where: str) -> None:
        from app.live import SAVE_NICE
        from collection import Recorder
        from collection.render_pool import RenderPool, Scene
        from collection.save_process import SaveProcess

        self.rolled, self.size, self.where = rolled, size, where
        self.tmp = tempfile.TemporaryDirectory()
        root, schema = Path(self.tmp.name) / "ds", rolled[0][0]
        if where == "here":
            self.pool, self.proc = RenderPool(nice=SAVE_NICE), None
            self.pool.warm_up(Scene("aloha", TASK, 0, (size, size)))
            self.rec = Recorder(root, schema, vcodec="h264")
        else:
            self.pool, self.proc = None, SaveProcess(nice=SAVE_NICE)
            self.rec = self.proc.open(root, schema, vcodec="h264")
        _, eps, goal = rolled[0]
        self._save_all([(schema, eps[:30], goal)])  # warm: lerobot's first save, the workers' scene

    def _save_all(self, rolled: list) -> int:
        from collection.annotations import EpisodeAnnotation
        from collection.render_pool import PooledRenderer, Scene

        futures = []
        for seed, (_, eps, goal) in enumerate(rolled):
            self.rec.start_episode(goal)
            for f in eps:
                self.rec.add_frame(f)
            scene = Scene("aloha", TASK, seed, (self.size, self.size))
            ann = EpisodeAnnotation(TASK, "aloha", "scripted", goal, seed=seed)
            render = scene if self.proc is not None else PooledRenderer(self.pool, scene)
            futures.append(self.rec.save_episode_async(ann, render))
        return sum(f.result(timeout=1800).num_frames for f in futures)

    def save(self) -> float:
        t0 = time.perf_counter()
        n = self._save_all(self.rolled)
        return n / (time.perf_counter() - t0)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.close()
        else:
            self.rec.close()
            self.pool.close()
        self.tmp.cleanup()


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
    from record_speed import rollout

    from app.live import SimLoop, favour_interactive_threads

    favour_interactive_threads()
    print("rolling out episodes and warming the savers ...", flush=True)
    rolled = [rollout(TASK, args.size, args.frames, seed) for seed in range(args.episodes)]
    savers = {where: _Saver(rolled, args.size, where) for where in ("here", "process")}
    teleop = _Teleop(args.size)
    loop = SimLoop(teleop.tick, fps=30, on_error=_errors.append)
    loop.start()
    results = {}
    try:
        time.sleep(2.0)  # the loop settles
        print("phase idle ...", flush=True)
        results["idle"] = _measure(loop, teleop, lambda: time.sleep(args.idle))
        for where, saver in savers.items():
            print(f"phase save {where} ...", flush=True)
            results[f"save {where}"] = _measure(loop, teleop, saver.save)
    finally:
        loop.stop()
        for saver in savers.values():
            saver.close()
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
