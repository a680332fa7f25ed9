"""wall-studio: the command line of Wall Studio; its entry point, and the commands of its own
(``tasks``, ``demos``, ``model-info``, ``serve``).

The other commands' parsers and handlers sit beside this module by concern: :mod:`app.cli.jobs`
(``train``, ``jobs``) and :mod:`app.cli.rollouts` (``eval``, ``offline-error``, ``ask``,
``serve-policy``). Each subcommand imports what it needs lazily, so `wall-studio tasks` starts in well
under a second; :func:`main` sets the process environment (:mod:`sim.env_defaults`) before any of it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cmd_tasks(args: argparse.Namespace) -> int:
    import sim
    from app.cli.suites import describe_suites, tasks_of

    if args.suites:
        suites = describe_suites()
        if args.json:
            print(json.dumps(suites, indent=2))
            return 0
        for s in suites:
            have = len(s["tasks"])
            print(f"{s['suite']:<14} {have} of {have + len(s['missing'])} report tasks here: {', '.join(s['tasks'])}")
            if s["missing"]:
                print(f"{'':<14} not in this sim: {', '.join(s['missing'])}")
        return 0
    rows = []
    for name in tasks_of(None, args.suite) if args.suite else sim.task_names():
        task = sim.get_task(name)
        rows.append(
            {
                "name": name,
                "title": task.title,
                "category": task.category,
                "description": task.description,
                "robots": list(task.robots),
                "rubric": [{"key": s.key, "points": s.points, "description": s.description} for s in task.steps],
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        print(f"{row['name']:<22} {row['title']}  ({row['category']})  [{', '.join(row['robots'])}]")
        print(f"{'':<22} {row['description']}")
        for step in row["rubric"]:
            print(f"{'':<24}{step['points']:>5g}  {step['description']}")
    return 0


def cmd_demos(args: argparse.Namespace) -> int:
    from app.cli.suites import tasks_of
    from app.errors import AppError

    tasks = tasks_of([args.task] if args.task else None, args.suite)
    if not tasks:
        raise AppError("demos needs --task TASK or --suite SUITE")
    if len(tasks) > 1 and args.dataset:
        raise AppError("--dataset names one dataset: with several tasks each gets its own <robot>_<task>")
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (what recording imports, before the freeze)

    from sim.env_defaults import freeze_imports

    freeze_imports()
    summaries = [_demos_of(task, args) for task in tasks]
    print(json.dumps(summaries[0] if len(summaries) == 1 else summaries, indent=2))
    return 0


def _demos_of(task: str, args: argparse.Namespace) -> dict:
    from collection import record_demos

    return record_demos(
        task=task,
        robot=args.robot,
        episodes=args.episodes,
        root=Path(args.root),
        seed=args.seed,
        fps=args.fps,
        image_size=(args.image_size, args.image_size),
        dataset=args.dataset,
        progress=True,
        vcodec=args.vcodec,
        workers=args.workers,
    )


def cmd_model_info(args: argparse.Namespace) -> int:
    import policy

    counts = policy.param_counts(policy.WallOSSConfig.preset(args.preset))
    if args.json:
        print(json.dumps({"preset": args.preset, **counts}, indent=2))
        return 0
    print(f"preset {args.preset}")
    for key, value in counts.items():
        print(f"  {key:<16} {value:>15,}")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from app.server import serve

    serve(host=args.host, port=args.port, data_dir=Path(args.data), open_browser=args.open)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wall-studio", description="Wall Studio: teleoperate, record, train, roll out."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("tasks", help="list tasks, their category, robots and rubric steps")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--suite", action="append", default=None, help="only this named suite's tasks (repeatable)")
    p.add_argument("--suites", action="store_true", help="list the named suites (zero-shot, finetune-19, ...)")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser("demos", help="record scripted-expert demonstrations to a LeRobot dataset")
    p.add_argument("--task", default=None)
    p.add_argument(
        "--suite",
        action="append",
        default=None,
        help="record every task of a named suite (repeatable), one dataset <robot>_<task> each",
    )
    p.add_argument("--robot", default="aloha")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--root", required=True, help="data folder holding the datasets")
    p.add_argument("--dataset", default=None, help="dataset name (default: <robot>_<task>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes that render the cameras (default: one per core); episodes stay in seed order",
    )
    p.add_argument(
        "--vcodec",
        default="h264",
        choices=("h264", "hevc", "libsvtav1"),
        help="video codec (h264: fast on a CPU; libsvtav1: lerobot's default, smaller files)",
    )
    p.set_defaults(func=cmd_demos)

    p = sub.add_parser("model-info", help="parameter counts of a model preset (meta device, no memory)")
    p.add_argument("--preset", default="wall-oss-0.5")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_model_info)

    p = sub.add_parser("serve", help="start the browser studio")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--data", default="wall_data", help="data folder (created if absent)")
    p.add_argument("--open", action="store_true", help="open the page in this machine's browser")
    p.set_defaults(func=cmd_serve)

    from app.cli.jobs import add_jobs_parser, add_train_parser
    from app.cli.rollouts import add_rollout_parsers

    add_train_parser(sub)
    add_jobs_parser(sub)
    add_rollout_parsers(sub)  # eval, offline-error, ask, serve-policy
    return parser


def main(argv: list[str] | None = None) -> int:
    from sim.env_defaults import configure_environment

    configure_environment()  # first: mujoco, huggingface_hub and tokenizers read it when first imported
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - one clear line for the user's mistakes
        from app.errors import user_errors

        if isinstance(exc, user_errors()):
            print(f"wall-studio {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise
