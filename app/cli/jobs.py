"""The job commands: ``wall-studio train`` (a trainer in the foreground) and ``wall-studio jobs
[list | show ID | cancel ID]`` (the background jobs of :mod:`app.jobs`).

Building these parsers imports neither torch nor the registry: the handlers import what they need.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from app.jobs import Job


def _format_row(job: Job) -> str:
    eta = job.eta_seconds()
    eta_s = f" eta {eta / 60:.1f} min" if eta is not None else ""
    return f"{job.id:>4}  {job.status:<9} {job.step:>7}/{job.total_steps:<7} {job.name:<28} {job.run_dir}{eta_s}"


def cmd_jobs(args) -> int:
    from app.errors import AppError
    from app.jobs import JobRegistry

    registry = JobRegistry(Path(args.data))
    try:
        if args.action == "list":
            jobs = registry.jobs()
            if args.json:
                print(json.dumps([j.summary() for j in jobs], indent=2))
            elif not jobs:
                print("no jobs")
            else:
                print(f"{'id':>4}  {'status':<9} {'step':>7}/{'total':<7} {'name':<28} run dir")
                for job in jobs:
                    print(_format_row(job))
            return 0
        if args.id is None:
            raise AppError(f"jobs {args.action} needs a job ID")
        if args.action == "show":
            job = registry.refresh(args.id)
            info = {
                **job.summary(),
                "argv": job.argv,
                "checkpoints": [str(p) for p in registry.checkpoints(job.id)],
                "log_tail": registry.log_tail(job.id),
            }
            if job.config.get("eval_task"):  # the learning curve: held-out progress per evaluated checkpoint
                info["eval_curve"] = registry.eval_curve(job.id)
            print(json.dumps(info, indent=2))
            return 0
        job = registry.cancel(args.id)
        print(f"job {job.id} {job.status}")
        return 0
    finally:
        registry.close()


def add_train_parser(sub):
    """``wall-studio train …``: hands its arguments to ``policy.train.cli`` (imported only when run,
    so building the CLI parser does not import torch)."""
    p = sub.add_parser(
        "train",
        help="fine-tune Wall-OSS on recorded datasets (see wall-studio train --help)",
        add_help=False,
        prefix_chars="\0",
    )
    p.add_argument("args", nargs=argparse.REMAINDER)

    def run(args) -> int:
        from policy.train.cli import main

        return main(args.args, prog="wall-studio train")

    p.set_defaults(func=run)
    return p


def add_jobs_parser(sub):
    """``wall-studio jobs``: for :func:`app.cli.main.build_parser`'s subparsers."""
    p = sub.add_parser("jobs", help="list, show or cancel background training jobs")
    p.add_argument("action", choices=("list", "show", "cancel"), nargs="?", default="list")
    p.add_argument("id", type=int, nargs="?", help="job id (show, cancel)")
    p.add_argument("--data", default="wall_data", help="data folder holding jobs.sqlite (default wall_data)")
    p.add_argument("--json", action="store_true", help="list as JSON")
    p.set_defaults(func=cmd_jobs)
    return p
