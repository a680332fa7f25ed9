"""Evaluation during training: the held-out learning curve of a job, ``<run>/eval_curve.json``.

The registry's eval watcher (:meth:`app.jobs.registry.JobRegistry.poll_evals`) runs
``app.rollouts.eval.launch_eval`` on each newest checkpoint (held-out layout seeds ``0..N-1``, one
evaluation at a time, at a lower CPU priority); this module reads, starts and settles the curve it
appends to, which the Train panel and ``wall-studio jobs show`` read.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.errors import AppError
from app.jobs.run_files import tail_lines, write_json

if TYPE_CHECKING:
    from app.jobs.registry import Job

EVAL_CURVE = "eval_curve.json"
EVALS_DIR = "evals"  # <run>/evals/step_N.json (+ .log): one report per evaluated checkpoint
CURVE_FORMAT = "wall-studio/eval-curve-v1"
EVAL_NICE = 10  # evaluations run behind the trainer (and the studio): the curve may lag, training must not
EVAL_LATENCY_S = 0.1  # a fixed policy latency: points stay comparable however busy the trainer keeps the CPU
EVAL_POLL_S = 3.0


def read_eval_curve(run_dir: Path) -> dict[str, Any]:
    """``<run>/eval_curve.json`` with every key present; an unreadable file gives an empty curve that
    says why under ``problem`` (the panel shows it instead of failing)."""
    curve: dict[str, Any] = {"format": CURVE_FORMAT, "points": [], "errors": [], "pending": None, "complete": False}
    path = Path(run_dir) / EVAL_CURVE
    if not path.is_file():
        return curve
    try:
        stored = json.loads(path.read_text())
        if not isinstance(stored, dict) or stored.get("format") != CURVE_FORMAT:
            raise ValueError(f"not a {CURVE_FORMAT} file")
    except (OSError, ValueError) as exc:
        return {**curve, "problem": f"{path} is unreadable: {exc}"}
    return {**curve, **stored}


def write_eval_curve(run_dir: Path, curve: dict[str, Any]) -> None:
    write_json(Path(run_dir) / EVAL_CURVE, {k: v for k, v in curve.items() if k != "problem"})


def new_eval_curve(config: dict[str, Any]) -> dict[str, Any]:
    n = int(config["eval_episodes"])
    return {
        "format": CURVE_FORMAT,
        "task": config["eval_task"],
        "robot": config["eval_robot"],
        "episodes": n,
        "seeds": [0, n - 1],
        "every_minutes": config["eval_every_minutes"],
        "points": [],
        "errors": [],
        "pending": None,
        "complete": False,
    }


def training_minutes(job: Job, step: int, checkpoint: Path | None = None) -> float | None:
    """Wall-clock minutes from the job's start to ``step`` (the metrics line of that step; else the
    checkpoint's write time): the x axis of the learning curve."""
    if job.started is None:
        return None
    from policy.train.metrics import iter_metrics

    when = next((r.get("time") for r in iter_metrics(job.run_dir / "metrics.jsonl") if r.get("step") == step), None)
    if when is None and checkpoint is not None:
        try:
            when = (checkpoint / "trainer.json").stat().st_mtime
        except OSError:
            return None
    return None if when is None else round(max(0.0, float(when) - job.started) / 60.0, 3)


def record_eval_result(run_dir: Path, pending: dict[str, Any], exit_code: int | None = None) -> dict[str, Any]:
    """Settle the finished evaluation ``pending`` into the curve file: a point from its report, or an
    error with the eval's last log lines. Returns the updated curve."""
    from app.rollouts import check_report

    curve = read_eval_curve(run_dir)
    out, log = Path(pending["out"]), Path(pending["log"])
    base = {
        "step": pending["step"],
        "checkpoint": pending["checkpoint"],
        "minutes": pending.get("minutes"),
        "started": pending["started"],
        "time": time.time(),
    }
    try:
        if exit_code not in (None, 0):
            raise AppError(f"evaluation exited with code {exit_code}")
        if not out.is_file():
            raise AppError("evaluation ended without writing its report")
        report = json.loads(out.read_text())
        check_report(report)
        task = report["tasks"].get(pending["task"]) or next(iter(report["tasks"].values()))
        curve["points"].append(
            {
                **base,
                "task": pending["task"],
                "progress": float(task["progress"]),
                "success_rate": float(task["success_rate"]),
                "episodes": len(task["episodes"]),
                "chunks": task.get("chunks"),
                "eval_seconds": report.get("seconds"),
                "report": str(out.relative_to(run_dir)) if out.is_relative_to(run_dir) else str(out),
            }
        )
        curve["points"].sort(key=lambda p: p["step"])
    except (AppError, OSError, ValueError, KeyError, TypeError, StopIteration) as exc:
        lines = tail_lines(log, 8)
        curve["errors"].append({**base, "error": str(exc) + ("\n" + "\n".join(lines) if lines else "")})
    curve["pending"] = None
    write_eval_curve(run_dir, curve)
    return curve
