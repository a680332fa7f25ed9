"""Headless evaluation: N seeded rollouts per task, rubric-scored, as a table and JSON.

Episode ``i`` of a task uses layout seed ``seed + i``, the torch seed ``seed + i`` for the flow noise
and the virtual clock (see :mod:`app.rollout`), so a result does not depend on how busy the machine
is. Episodes run in parallel processes (``spawn``; ``min(cores, episodes)`` workers unless told),
each of which loads the policy once and answers on a thread.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from app.errors import AppError

FORMAT = "wall-studio/eval-v1"
_POLICY = None  # the policy of an evaluation worker process


@dataclass(frozen=True)
class EvalConfig:
    checkpoint: str
    tasks: tuple[str, ...]
    episodes: int = 10
    robot: str = "aloha"
    seed: int = 0
    fps: int = 30
    image_size: tuple[int, int] = (224, 224)
    max_steps: int | None = None  # None = each task's own limit
    workers: int | None = None  # None = min(cores, total episodes); 0 = in this process
    smooth: bool = True
    latency_s: float | None = None  # fixed latency for the virtual clock; None = measured
    threads: int = 1  # torch threads per worker process
    source: str | None = None  # whose state statistics, for a checkpoint trained on several datasets

    def __post_init__(self) -> None:
        if not self.tasks:
            raise AppError("evaluation needs at least one --task")
        if self.episodes < 1:
            raise AppError(f"--episodes must be >= 1, got {self.episodes}")


def _init_worker(checkpoint: str, threads: int, source: str | None = None) -> None:
    global _POLICY
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    from app.policy_worker import ThreadPolicy
    from policy.inference import InferenceConfig, load_policy

    torch.set_num_threads(max(1, threads))
    _POLICY = ThreadPolicy(load_policy(checkpoint, InferenceConfig(source=source)))


def _episode(task: str, seed: int, config: EvalConfig) -> dict[str, Any]:
    import torch

    import sim
    from app.rollout import Rollout, RolloutConfig

    torch.manual_seed(seed)
    env = sim.make_env(config.robot, task, seed=seed, fps=config.fps, image_size=tuple(config.image_size))
    timeline: list[dict] = []

    def on_tick(out: dict) -> None:
        for e in out["rubric_events"]:
            timeline.append({"key": e.key, "points": e.points, "frame": e.frame, "time": e.time,
                             "progress": float(env.rubric.progress)})

    t0 = time.perf_counter()
    try:
        rollout = Rollout(env, _POLICY, RolloutConfig(clock="virtual", smooth=config.smooth,
                                                      max_steps=config.max_steps, latency_s=config.latency_s))
        result = rollout.run(on_tick=on_tick)
    finally:
        env.close()
    result["rubric"] = timeline
    result["seconds"] = round(time.perf_counter() - t0, 3)
    return result


def _run_one(args: tuple[str, int, EvalConfig]) -> dict[str, Any]:
    return _episode(*args)


def worker_count(config: EvalConfig, total: int) -> int:
    if config.workers is not None:
        return max(0, config.workers)
    return max(1, min(os.cpu_count() or 1, total))


def evaluate(config: EvalConfig, progress: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Run every episode; returns the JSON-able report (see :func:`summarise`)."""
    import sim
    from policy.inference import resolve_checkpoint

    for task in config.tasks:  # fail before any process starts
        if config.robot not in sim.get_task(task).robots:
            raise AppError(f"task {task!r} does not support robot {config.robot!r}; it supports {sim.get_task(task).robots}")
    files = resolve_checkpoint(config.checkpoint)
    jobs = [(task, config.seed + i, config) for task in config.tasks for i in range(config.episodes)]
    n = worker_count(config, len(jobs))
    t0 = time.perf_counter()
    results: list[dict] = []
    if n == 0:
        _init_worker(str(files.directory), config.threads, config.source)
        for job in jobs:
            results.append(_run_one(job))
            if progress:
                progress(results[-1])
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(str(files.directory), config.threads, config.source)) as pool:
            for r in pool.map(_run_one, jobs):
                results.append(r)
                if progress:
                    progress(r)
    report = summarise(results, config)
    report.update(checkpoint=str(files.directory), step=files.step, workers=n,
                  seconds=round(time.perf_counter() - t0, 3))
    return report


def summarise(results: list[dict], config: EvalConfig) -> dict[str, Any]:
    tasks: dict[str, dict] = {}
    for task in config.tasks:
        eps = [r for r in results if r["task"] == task]
        tasks[task] = {
            "progress": sum(r["progress"] for r in eps) / len(eps),
            "success_rate": sum(r["success"] for r in eps) / len(eps),
            "episodes": eps,
        }
    lat = sorted(r["latency_s"]["median"] for r in results if r["latency_s"]["median"] is not None)
    return {
        "format": FORMAT,
        "config": {**asdict(config), "tasks": list(config.tasks), "image_size": list(config.image_size)},
        "tasks": tasks,
        "average": {"progress": sum(t["progress"] for t in tasks.values()) / len(tasks),
                    "success_rate": sum(t["success_rate"] for t in tasks.values()) / len(tasks)},
        "latency_s_median": lat[len(lat) // 2] if lat else None,
    }


def format_table(report: dict[str, Any]) -> str:
    """Per-task task progress (max 100) and success rate, then the averages: the appendix layout."""
    import sim

    rows = [("Task", "Progress", "Success", "Episodes")]
    for name, t in report["tasks"].items():
        rows.append((sim.get_task(name).title, f"{t['progress']:.1f}", f"{100 * t['success_rate']:.0f}%",
                     str(len(t["episodes"]))))
    avg = report["average"]
    rows.append(("Average", f"{avg['progress']:.1f}", f"{100 * avg['success_rate']:.0f}%", ""))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    line = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    sep = "-" * len(line(rows[0]))
    return "\n".join([line(rows[0]), sep, *map(line, rows[1:-1]), sep, line(rows[-1])])


def write_report(report: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))
    return path


EPISODE_KEYS = ("task", "robot", "seed", "steps", "progress", "success", "rubric", "latency_s", "faults", "chunks")


def check_report(report: dict[str, Any]) -> None:
    """Raise AppError if ``report`` is not an evaluation report (used on files read back)."""
    problems = []
    if report.get("format") != FORMAT:
        problems.append(f"format {report.get('format')!r} != {FORMAT!r}")
    for name, t in (report.get("tasks") or {}).items():
        for key in ("progress", "success_rate", "episodes"):
            if key not in t:
                problems.append(f"task {name} lacks {key}")
        for ep in t.get("episodes", []):
            missing = [k for k in EPISODE_KEYS if k not in ep]
            if missing:
                problems.append(f"task {name} episode {ep.get('seed')} lacks {missing}")
    if "average" not in report:
        problems.append("no average")
    if problems:
        raise AppError("not an evaluation report: " + "; ".join(problems))


@dataclass
class EvalJob:
    """An evaluation running in the background (``python -m app.rollout_cli eval``), writing ``out``."""

    process: Any  # subprocess.Popen
    out: Path
    log: Path
    started: float = field(default_factory=time.time)

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def report(self) -> dict[str, Any] | None:
        """The finished report, or None while running; a failed run raises AppError with its log tail."""
        if self.running:
            return None
        if self.process.returncode != 0 or not self.out.is_file():
            tail = self.log.read_text(errors="replace").splitlines()[-8:] if self.log.is_file() else []
            raise AppError(f"evaluation failed (exit {self.process.returncode}): " + " | ".join(tail))
        report = json.loads(self.out.read_text())
        check_report(report)
        return report

    def cancel(self) -> None:
        if self.running:
            self.process.terminate()
            self.process.wait(10)


def launch_eval(config: EvalConfig, out: str | Path) -> EvalJob:
    """Start ``config`` as a background process; its log sits beside ``out``."""
    import subprocess
    import sys

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "app.rollout_cli", "eval", "--checkpoint", config.checkpoint,
            "--episodes", str(config.episodes), "--robot", config.robot, "--seed", str(config.seed),
            "--fps", str(config.fps), "--image-size", str(config.image_size[0]), "--json", str(out)]
    for t in config.tasks:
        argv += ["--task", t]
    for flag, value in (("--max-steps", config.max_steps), ("--workers", config.workers),
                        ("--latency", config.latency_s), ("--source", config.source)):
        if value is not None:
            argv += [flag, str(value)]
    if not config.smooth:
        argv.append("--raw")
    log = out.with_suffix(".log")
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with log.open("ab") as fh:
        proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=root, env=env,
                                start_new_session=True)
    return EvalJob(proc, out, log)
