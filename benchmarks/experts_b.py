"""Mean task progress of the scripted experts of tasks B over seeds (the bar is >= 90).

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/experts_b.py [--seeds 10] [--first-seed 0] [--fps 20] [--task NAME]

Prints one line per (task, robot): mean / min progress, success rate and the median wall time per episode.
"""

from __future__ import annotations

import argparse
import statistics
import time

import sim.tasks.cup_grasping  # noqa: F401  (registers the task)
import sim.tasks.earphone_sorting  # noqa: F401
import sim.tasks.pot_lid_covering  # noqa: F401
import sim.tasks.seq_button_press  # noqa: F401
import sim.tasks.spoon_in_bowl  # noqa: F401
from sim.env import make_env
from sim.tasks.base import get_task

TASKS = ("cup_grasping", "pot_lid_covering", "spoon_in_bowl", "seq_button_press", "earphone_sorting")


def run(task: str, robot: str, seeds: range, fps: int) -> tuple[list[float], list[bool], list[float]]:
    env = make_env(robot, task, seed=seeds[0], fps=fps, image_size=(32, 32))
    progress, success, wall = [], [], []
    for seed in seeds:
        env.reset(seed)
        expert = env.task.expert(env.layout)
        t0 = time.perf_counter()
        while not env.done:
            env.step(expert.act(env.view))
        wall.append(time.perf_counter() - t0)
        progress.append(env.rubric.progress)
        success.append(env.rubric.success)
    return progress, success, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--fps", type=int, default=20)
    parser.add_argument("--task", choices=TASKS, default=None)
    args = parser.parse_args()
    for task in [args.task] if args.task else TASKS:
        for robot in get_task(task).robots:
            seeds = range(args.first_seed, args.first_seed + args.seeds)
            progress, success, wall = run(task, robot, seeds, args.fps)
            print(
                f"{task:18s} {robot:13s} mean {statistics.mean(progress):5.1f}  min {min(progress):5.1f}  "
                f"success {sum(success)}/{len(success)}  median {statistics.median(wall):.1f} s/episode"
                + "".join(f"  seed {s}: {p:.0f}" for s, p in zip(seeds, progress) if p < 100.0),
                flush=True,
            )


if __name__ == "__main__":
    main()
