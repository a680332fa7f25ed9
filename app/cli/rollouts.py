"""The rollout commands: ``wall-studio eval``, ``offline-error``, ``ask`` and ``serve-policy``.

:mod:`app.cli.main` calls :func:`add_rollout_parsers` (or the four ``add_*_parser`` functions) on its
subparsers; every handler imports what it needs lazily (the logic is in :mod:`app.rollouts` and
:mod:`policy.serving`). The browser's background evaluations run ``python -m app.cli eval ...``.
"""

from __future__ import annotations

import argparse
import json


def cmd_eval(args: argparse.Namespace) -> int:
    from app.cli.suites import tasks_of
    from app.rollouts import EvalConfig, evaluate, format_table, write_report

    cfg = EvalConfig(
        checkpoint=args.checkpoint,
        tasks=tasks_of(args.task, args.suite),
        episodes=args.episodes,
        robot=args.robot,
        seed=args.seed,
        fps=args.fps,
        image_size=(args.image_size, args.image_size),
        max_steps=args.max_steps,
        workers=args.workers,
        smooth=not args.raw,
        latency_s=args.latency,
        source=args.source,
        oracle=args.oracle,
        dataset=args.dataset,
        action_stats=args.action_stats,
        action_clip=args.action_clip,
        rotation_clip=args.rotation_clip,
        horizon=args.horizon,
    )

    def progress(r: dict) -> None:
        ref = r.get("reference_progress")
        print(
            f"  {r['task']} seed {r['seed']}: progress {r['progress']:.0f}%"
            + (f" (reference {ref:.0f}%)" if ref is not None else "")
            + f"  success {r['success']}  steps {r['steps']}  chunks {r['executed_chunks']} executed / "
            f"{r['clipped_chunks']} clipped / {r['rejected_chunks']} rejected  "
            f"latency {r['latency_s']['median'] or 0:.3f} s",
            flush=True,
        )

    report = evaluate(cfg, progress=progress)
    print(format_table(report))
    if args.json:
        print(f"wrote {write_report(report, args.json)}")
    return 0


def cmd_offline_error(args: argparse.Namespace) -> int:
    from app.rollouts import format_errors, offline_error

    report = offline_error(args.checkpoint, args.dataset, args.episodes, args.every, first=args.first)
    print(format_errors(report))
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0


def cmd_ask(args: argparse.Namespace) -> int:
    from app.rollouts import ask_files

    result = ask_files(args.checkpoint, args.image, args.question, args.max_new_tokens, args.out)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(result["text"])
        for g in result["groundings"]:
            print(f"  {g['kind']} {g['coords']}")
        if result.get("written"):
            print(f"drawn on {result['written']}")
    return 0


def cmd_serve_policy(args: argparse.Namespace) -> int:
    import torch

    from policy.inference import InferenceConfig, load_policy
    from policy.serving import PolicyServer

    if args.threads:
        torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint, InferenceConfig(device=args.device, source=args.source))
    server = PolicyServer(policy, args.host, args.port)
    print(f"policy server: ws://{args.host}:{args.port}  ({policy.metadata['checkpoint']})", flush=True)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {args.host}: other machines on the network can query the policy", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


_CKPT_HELP = "a checkpoint folder, or a run dir (meaning its latest checkpoint)"


def add_eval_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("eval", help="headless rubric-scored rollouts of a checkpoint (or an oracle)")
    p.add_argument("--checkpoint", default=None, help=_CKPT_HELP)
    p.add_argument(
        "--oracle",
        choices=("expert", "replay"),
        default=None,
        help="instead of a checkpoint: the scripted expert's own chunks (expert), or a recorded "
        "dataset's training chunks on each episode's layout (replay, with --dataset); both run "
        "through the same chunk execution path and are compared with their reference",
    )
    p.add_argument("--dataset", default=None, help="the dataset the replay oracle replays (its first --episodes)")
    p.add_argument(
        "--action-stats",
        choices=("pooled", "rows"),
        default="pooled",
        help="with --oracle replay: normalise the replayed chunks as training does with "
        "`--action-stats` pooled (the default) or per chunk row",
    )
    p.add_argument(
        "--action-clip",
        type=float,
        default=None,
        help="with --oracle replay: clamp the replayed chunks' normalised targets as `wall-studio train "
        "--action-clip` does (default: training's, 1.5)",
    )
    p.add_argument(
        "--rotation-clip",
        type=float,
        default=None,
        help="with --oracle replay: the clamp of the arms' rotation targets alone, as `wall-studio train "
        "--rotation-clip` (default: --action-clip)",
    )
    p.add_argument("--task", action="append", default=None, help="task to evaluate (repeatable)")
    p.add_argument(
        "--suite",
        action="append",
        default=None,
        metavar="SUITE",
        help="a named suite of the report's tasks (repeatable; see `wall-studio tasks --suites`): "
        "its tasks that this sim has, besides any --task",
    )
    p.add_argument("--episodes", type=int, default=10, help="seeded episodes per task")
    p.add_argument("--robot", default="aloha")
    p.add_argument("--seed", type=int, default=0, help="episode i uses layout seed SEED + i")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--max-steps", type=int, default=None, help="cap on control ticks (default: the task's)")
    p.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: min(cores, episodes); 0: inline)"
    )
    p.add_argument("--latency", type=float, default=None, help="fixed policy latency [s] (default: measured)")
    p.add_argument("--raw", action="store_true", help="execute chunks raw, without ruckig smoothing")
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="chunk rows kept per chunk (default: the checkpoint's --execute-rows, else one second); fewer "
        "re-plans sooner, more closed-loop",
    )
    p.add_argument("--source", default=None, help="dataset whose state statistics to use (multi-dataset runs)")
    p.add_argument("--json", default=None, metavar="OUT", help="write the full report (per-episode timelines) here")
    p.set_defaults(func=cmd_eval)
    return p


def add_offline_error_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("offline-error", help="a checkpoint's chunk error on recorded frames (mm, degrees, gripper)")
    p.add_argument("--checkpoint", required=True, help=_CKPT_HELP)
    p.add_argument("--dataset", required=True, help="a recorded dataset (e.g. the training data, or held-out demos)")
    p.add_argument("--episodes", type=int, default=4, help="its first N episodes")
    p.add_argument("--every", type=int, default=10, help="every K-th frame of each")
    p.add_argument(
        "--first",
        type=int,
        default=None,
        metavar="K",
        help="only each episode's first K frames (1: episode starts, where only the cameras show the layout)",
    )
    p.add_argument("--json", default=None, metavar="OUT")
    p.set_defaults(func=cmd_offline_error)
    return p


def add_ask_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("ask", help="ask the model a question about images (text answer, groundings drawn)")
    p.add_argument("--checkpoint", required=True, help=_CKPT_HELP)
    p.add_argument("--image", action="append", required=True, help="image file (repeatable; named by its stem)")
    p.add_argument("--question", required=True)
    p.add_argument("--max-new-tokens", type=int, default=64)
    p.add_argument("--out", default=None, help="folder for the image with the answer's points / boxes drawn")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_ask)
    return p


def add_serve_policy_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("serve-policy", help="serve a checkpoint over websocket + msgpack (openpi style)")
    p.add_argument("--checkpoint", required=True, help=_CKPT_HELP)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--source", default=None, help="dataset whose state statistics to use (multi-dataset runs)")
    p.set_defaults(func=cmd_serve_policy)
    return p


def add_rollout_parsers(sub) -> None:
    add_eval_parser(sub)
    add_offline_error_parser(sub)
    add_ask_parser(sub)
    add_serve_policy_parser(sub)
