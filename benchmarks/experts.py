"""Mean task progress of scripted experts over seeds (the bar is >= 90), per task and robot.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/experts.py [TASK ...] [--seeds 10] [--fps 30] [--robot NAME]

Without task names it runs every registered task. Prints one line per (task, robot): mean / min
progress, success count, median control ticks and wall time per episode.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass

from sim.env import make_env
from sim.tasks import get_task, task_names


@dataclass(frozen=True)
class ExpertScore:
    task: str
    robot: str
    progress: tuple[float, ...]  # per seed, percent
    success: tuple[bool, ...]
    ticks: tuple[int, ...]
    wall_s: tuple[float, ...]

    @property
    def mean(self) -> float:
        return statistics.mean(self.progress)

    def line(self) -> str:
        return (
            f"{self.task:20s} {self.robot:13s} mean {self.mean:5.1f}  min {min(self.progress):5.1f}  "
            f"success {sum(self.success)}/{len(self.success)}  median {statistics.median(self.ticks):5.0f} ticks  "
            f"{statistics.median(self.wall_s):.1f} s/episode"
        )


def run_expert(task: str, robot: str, seeds: range, fps: int) -> ExpertScore:
    env = make_env(robot, task, seed=seeds[0], fps=fps, image_size=(32, 32))
    progress, success, ticks, wall = [], [], [], []
    for seed in seeds:
        env.reset(seed)
        expert = env.task.expert(env.layout)
        t0 = time.perf_counter()
        while not env.done:
            env.step(expert.act(env.view))
        wall.append(time.perf_counter() - t0)
        progress.append(env.rubric.progress)
        success.append(env.rubric.success)
        ticks.append(env.frame)
    env.close()
    return ExpertScore(task, robot, tuple(progress), tuple(success), tuple(ticks), tuple(wall))


def benchmark(
    tasks: list[str] | tuple[str, ...], seeds: int = 10, fps: int = 30, robots: tuple[str, ...] | None = None
) -> list[ExpertScore]:
    """Run each task's expert on seeds ``0..seeds-1`` for each robot it supports; print and return the scores."""
    scores = []
    for task in tasks:
        for robot in robots or get_task(task).robots:
            score = run_expert(task, robot, range(seeds), fps)
            print(score.line(), flush=True)
            scores.append(score)
    return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tasks", nargs="*", default=task_names())
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--robot", default=None, help="only this robot (default: every robot the task supports)")
    args = parser.parse_args()
    benchmark(args.tasks, args.seeds, args.fps, (args.robot,) if args.robot else None)


if __name__ == "__main__":
    main()
