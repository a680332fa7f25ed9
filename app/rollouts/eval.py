"""Headless evaluation: N seeded rollouts per task, rubric-scored, as a table and JSON.

Episode ``i`` of a task uses layout seed ``seed + i``, the torch seed ``seed + i`` for the flow noise
and the virtual clock (see :mod:`app.rollouts.engine`), so a result does not depend on how busy the machine
is. Episodes run in parallel processes (``spawn``; ``min(cores, episodes)`` workers unless told),
each of which loads the policy once and answers on a thread.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from app.errors import AppError

FORMAT = "wall-studio/eval-v1"
_POLICY = None  # the policy of an evaluation worker process


@dataclass(frozen=True)
class EvalConfig:
    checkpoint: str | None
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
    horizon: int | None = None  # chunk rows executed before the next chunk takes over; None = the checkpoint's
    oracle: str | None = None  # "expert" / "replay" instead of a checkpoint (app.rollouts.oracles)
    dataset: str | None = None  # the recorded dataset the replay oracle replays
    action_stats: str = "pooled"  # the replay oracle's action quantiles: "pooled" or per chunk "rows"
    action_clip: float | None = None  # the replay oracle's clamp of normalised targets; None: training's default
    rotation_clip: float | None = None  # ... of the arms' rotation targets alone; None: action_clip

    def __post_init__(self) -> None:
        from app.rollouts.oracles import ORACLES
        from policy.data.normalize import ACTION_STATS_KINDS

        if self.oracle is not None and self.oracle not in ORACLES:
            raise AppError(f"unknown oracle {self.oracle!r}; valid: {', '.join(ORACLES)}")
        if self.oracle is None and not self.checkpoint:
            raise AppError("evaluation needs a --checkpoint (or an --oracle)")
        if self.oracle == "replay" and not self.dataset:
            raise AppError("the replay oracle needs --dataset DIR (a studio-recorded dataset)")
        if self.action_stats not in ACTION_STATS_KINDS:
            raise AppError(f"unknown action_stats {self.action_stats!r}; valid: {', '.join(ACTION_STATS_KINDS)}")
        self._check_clips()
        if not self.tasks and self.oracle != "replay":
            raise AppError("evaluation needs at least one --task")
        if self.episodes < 1:
            raise AppError(f"--episodes must be >= 1, got {self.episodes}")

    def _check_clips(self) -> None:
        if self.action_clip is None and self.rotation_clip is None:
            return
        if self.oracle != "replay":
            raise AppError("--action-clip / --rotation-clip set the replay oracle's clamp; a checkpoint keeps its own")
        from policy.data.pipeline import ACTION_CLIP, action_bounds
        from policy.errors import PolicyError

        try:
            action_bounds(ACTION_CLIP if self.action_clip is None else self.action_clip, self.rotation_clip)
        except PolicyError as e:
            raise AppError(str(e)) from None


@dataclass(frozen=True)
class EpisodeJob:
    task: str
    robot: str
    seed: int
    episode: int | None = None  # the dataset episode a replay oracle replays
    reference: float | None = None  # the progress the oracle is compared with (the demo's, for replay)


def _init_worker(config: EvalConfig) -> None:
    global _POLICY
    from sim.env_defaults import configure_environment

    configure_environment()  # a spawned worker process: an entry point of its own
    import torch

    torch.set_num_threads(max(1, config.threads))
    if config.oracle == "replay":
        from app.rollouts.oracles import replay_episodes

        clips = {"action_clip": config.action_clip, "rotation_clip": config.rotation_clip}
        _POLICY = replay_episodes(config.dataset, action_stats=config.action_stats, **clips)[0]  # each episode's oracle
    elif config.oracle is None:
        from app.rollouts.policy_worker import ThreadPolicy
        from policy.inference import InferenceConfig, load_policy

        _POLICY = ThreadPolicy(load_policy(config.checkpoint, InferenceConfig(source=config.source)))


def _episode_policy(job: EpisodeJob, env, config: EvalConfig):
    """The policy source of one episode: the worker's checkpoint, or an oracle bound to ``env``."""
    from app.rollouts.oracles import ExpertOracle, ReplayOracle
    from app.rollouts.policy_worker import ThreadPolicy

    if config.oracle == "expert":
        return ThreadPolicy(ExpertOracle(env))
    if config.oracle == "replay":
        return ThreadPolicy(ReplayOracle(_POLICY, job.episode, env))
    return _POLICY


def expert_progress(task: str, robot: str, seed: int, fps: int, max_steps: int | None = None) -> float:
    """Task progress of the scripted expert acting directly (no chunks), the expert oracle's reference."""
    import sim

    env = sim.make_env(robot, task, seed=seed, fps=fps, image_size=(8, 8))
    try:
        expert = env.task.expert(env.layout)
        for _ in range(min(max_steps or env.task.max_steps, env.task.max_steps)):
            env.step(expert.act(env.view))
            if env.done or expert.done:
                break
        return float(env.rubric.progress)
    finally:
        env.close()


def _episode(job: EpisodeJob, config: EvalConfig) -> dict[str, Any]:
    import torch

    import sim
    from app.rollouts.engine import Rollout, RolloutConfig

    torch.manual_seed(job.seed)
    env = sim.make_env(job.robot, job.task, seed=job.seed, fps=config.fps, image_size=tuple(config.image_size))
    timeline: list[dict] = []

    def on_tick(out: dict) -> None:
        for e in out["rubric_events"]:
            timeline.append(
                {
                    "key": e.key,
                    "points": e.points,
                    "frame": e.frame,
                    "time": e.time,
                    "progress": float(env.rubric.progress),
                }
            )

    t0 = time.perf_counter()
    policy = _episode_policy(job, env, config)
    try:
        rollout = Rollout(
            env,
            policy,
            RolloutConfig(
                clock="virtual",
                smooth=config.smooth,
                horizon=config.horizon,
                max_steps=config.max_steps,
                latency_s=config.latency_s,
            ),
        )
        result = rollout.run(on_tick=on_tick)
    finally:
        if policy is not _POLICY:
            policy.close()
            getattr(policy.policy, "close", lambda: None)()
        env.close()
    result["rubric"] = timeline
    result["seconds"] = round(time.perf_counter() - t0, 3)
    if config.oracle == "expert":
        result["reference_progress"] = expert_progress(job.task, job.robot, job.seed, config.fps, config.max_steps)
    elif job.reference is not None:
        result["reference_progress"] = job.reference
    if job.episode is not None:
        result["episode"] = job.episode
    return result


def _run_one(args: tuple[EpisodeJob, EvalConfig]) -> dict[str, Any]:
    return _episode(*args)


def worker_count(config: EvalConfig, total: int) -> int:
    if config.workers is not None:
        return max(0, config.workers)
    return max(1, min(os.cpu_count() or 1, total))


def episode_jobs(config: EvalConfig) -> list[EpisodeJob]:
    """Every episode of the evaluation, checked before any process starts."""
    import sim

    if config.oracle == "replay":
        from app.rollouts.oracles import replay_episodes

        _, rows = replay_episodes(config.dataset, config.episodes)
        return [EpisodeJob(r["task"], r["robot"], r["seed"], r["episode"], r["demo_progress"]) for r in rows]
    for task in config.tasks:
        if config.robot not in sim.get_task(task).robots:
            raise AppError(
                f"task {task!r} does not support robot {config.robot!r}; it supports {sim.get_task(task).robots}"
            )
    return [EpisodeJob(task, config.robot, config.seed + i) for task in config.tasks for i in range(config.episodes)]


def evaluate(config: EvalConfig, progress: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Run every episode; returns the JSON-able report (see :func:`summarise`)."""
    files = None
    if config.oracle is None:
        from policy.inference import resolve_checkpoint

        files = resolve_checkpoint(config.checkpoint)
        config = replace(config, checkpoint=str(files.directory))
    jobs = [(job, config) for job in episode_jobs(config)]
    n = worker_count(config, len(jobs))
    t0 = time.perf_counter()
    results: list[dict] = []
    if n == 0:
        _init_worker(config)
        for job in jobs:
            results.append(_run_one(job))
            if progress:
                progress(results[-1])
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(
            n, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(config,)
        ) as pool:
            for r in pool.map(_run_one, jobs):
                results.append(r)
                if progress:
                    progress(r)
    report = summarise(results, config)
    report.update(
        checkpoint=str(files.directory) if files else f"oracle:{config.oracle}",
        step=files.step if files else None,
        workers=n,
        seconds=round(time.perf_counter() - t0, 3),
    )
    return report


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else 0.0


def summarise(results: list[dict], config: EvalConfig) -> dict[str, Any]:
    tasks: dict[str, dict] = {}
    for task in dict.fromkeys(r["task"] for r in results):
        eps = [r for r in results if r["task"] == task]
        tasks[task] = {
            "progress": _mean([r["progress"] for r in eps]),
            "success_rate": _mean([float(r["success"]) for r in eps]),
            "chunks": {k: sum(r.get(f"{k}_chunks", 0) for r in eps) for k in ("executed", "clipped", "rejected")},
            "episodes": eps,
        }
        refs = [r["reference_progress"] for r in eps if r.get("reference_progress") is not None]
        if refs:
            tasks[task]["reference_progress"] = _mean(refs)
    lat = sorted(r["latency_s"]["median"] for r in results if r["latency_s"]["median"] is not None)
    report = {
        "format": FORMAT,
        "config": {**asdict(config), "tasks": list(config.tasks), "image_size": list(config.image_size)},
        "tasks": tasks,
        "average": {
            "progress": _mean([t["progress"] for t in tasks.values()]),
            "success_rate": _mean([t["success_rate"] for t in tasks.values()]),
        },
        "chunks": {k: sum(t["chunks"][k] for t in tasks.values()) for k in ("executed", "clipped", "rejected")},
        "latency_s_median": lat[len(lat) // 2] if lat else None,
    }
    refs = [t["reference_progress"] for t in tasks.values() if "reference_progress" in t]
    if refs:
        report["average"]["reference_progress"] = _mean(refs)
    report["categories"] = _by_category(tasks)
    return report


def _by_category(tasks: dict[str, dict]) -> dict[str, dict]:
    """Mean task progress per report category (semantic, rigid, ...), as the report's figure averages them."""
    import sim

    groups: dict[str, list[str]] = {}
    for name in tasks:
        groups.setdefault(sim.get_task(name).category, []).append(name)
    order = [c for c in sim.CATEGORIES if c in groups]
    return {
        c: {
            "tasks": groups[c],
            "progress": _mean([tasks[n]["progress"] for n in groups[c]]),
            "success_rate": _mean([tasks[n]["success_rate"] for n in groups[c]]),
        }
        for c in order
    }


def format_table(report: dict[str, Any]) -> str:
    """Per-task task progress (max 100) and success rate, then the averages: the appendix layout.

    An oracle's report adds the reference it is compared with (the expert acting directly, or the
    recorded demo) and the ratio; every report counts the chunks executed, clipped and rejected.
    """
    import sim

    has_ref = "reference_progress" in report["average"]
    head = (
        ("Task", "Progress", "Success", "Episodes")
        + (("Reference", "Ratio") if has_ref else ())
        + ("Chunks exec/clip/rej",)
    )

    def row(title: str, t: dict, episodes: str) -> tuple[str, ...]:
        cells = (title, f"{t['progress']:.1f}", f"{100 * t['success_rate']:.0f}%", episodes)
        if has_ref:
            ref = t.get("reference_progress")
            cells += (f"{ref:.1f}", f"{t['progress'] / ref:.3f}" if ref else "-") if ref is not None else ("-", "-")
        c = t.get("chunks")
        return cells + (f"{c['executed']}/{c['clipped']}/{c['rejected']}" if c else "",)

    rows = [head] + [row(sim.get_task(name).title, t, str(len(t["episodes"]))) for name, t in report["tasks"].items()]
    rows.append(row("Average", {**report["average"], "chunks": report.get("chunks")}, ""))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    sep = "-" * len(line(rows[0]))
    table = [line(rows[0]), sep, *map(line, rows[1:-1]), sep, line(rows[-1])]
    categories = report.get("categories") or {}
    if len(categories) > 1:  # one category is the average already
        table += [
            "",
            "By category: "
            + "  ".join(
                f"{c} {v['progress']:.1f} ({len(v['tasks'])} task{'s' if len(v['tasks']) > 1 else ''})"
                for c, v in categories.items()
            ),
        ]
    return "\n".join(table)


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
    """An evaluation running in the background (``python -m app.cli eval``), writing ``out``."""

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
    argv = [
        sys.executable,
        "-m",
        "app.cli",
        "eval",
        "--checkpoint",
        config.checkpoint,
        "--episodes",
        str(config.episodes),
        "--robot",
        config.robot,
        "--seed",
        str(config.seed),
        "--fps",
        str(config.fps),
        "--image-size",
        str(config.image_size[0]),
        "--json",
        str(out),
    ]
    for t in config.tasks:
        argv += ["--task", t]
    for flag, value in (
        ("--max-steps", config.max_steps),
        ("--workers", config.workers),
        ("--latency", config.latency_s),
        ("--source", config.source),
    ):
        if value is not None:
            argv += [flag, str(value)]
    if not config.smooth:
        argv.append("--raw")
    log = out.with_suffix(".log")
    root = Path(__file__).resolve().parents[2]  # the project root, where ``-m app.cli`` resolves
    from sim.env_defaults import child_environment

    with log.open("ab") as fh:
        proc = subprocess.Popen(
            argv,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=root,
            env=child_environment(),
            start_new_session=True,
        )
    return EvalJob(proc, out, log)
