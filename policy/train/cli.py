"""Command line of training: ``wall-studio train …`` and ``python -m policy.train …`` (also under torchrun).

Every option defaults to None here so that ``--resume`` can tell what the user actually gave (a
given value that would change the saved run is refused) from what the config's defaults fill in.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from policy.errors import PolicyError
from policy.train.config import TrainConfig
from policy.train.distributed import FSDP_CHOICES

# argparse dest -> TrainConfig field, for the options whose names differ
_RENAMES = {"dataset": "datasets"}


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from policy.config import WallOSSConfig

    p.add_argument("--dataset", action="append", metavar="DIR", help="LeRobot dataset folder (repeat for several)")
    p.add_argument(
        "--suite",
        action="append",
        metavar="SUITE",
        help="multi-task: add DATA_ROOT/<robot>_<task> for every task of a named suite of the report "
        "(zero-shot, finetune-19, multitask-10, ...; repeatable); record them with "
        "`wall-studio demos --suite SUITE --root DATA_ROOT`",
    )
    p.add_argument("--data-root", metavar="DATA_ROOT", help="with --suite: the folder holding the datasets")
    p.add_argument("--robot", help="with --suite: the robot whose datasets to use (default aloha)")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder: checkpoints/, metrics.jsonl, latest")
    p.add_argument("--preset", choices=WallOSSConfig.presets(), help="model preset (default wall-oss-0.5)")
    p.add_argument("--steps", type=int, help="optimizer steps in total (default 1000)")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR from its latest checkpoint")
    p.add_argument("--save-every", type=int, help="checkpoint every K steps (default 500; always at the end)")
    p.add_argument(
        "--init",
        metavar="CHECKPOINT_OR_QWEN_DIR",
        help="start from a WallOSS checkpoint, a released Wall-OSS-0.5 folder (either layout) or a Qwen2.5-VL folder",
    )
    p.add_argument(
        "--init-stats",
        choices=("release", "dataset"),
        help="with a released --init: its q01/q99 statistics (default) or the dataset's",
    )
    p.add_argument(
        "--lr",
        type=float,
        help="peak learning rate of AdamW and Muon (default: the recipe's, "
        "5e-5 fine-tuning with --init, 1e-3 from scratch)",
    )
    p.add_argument(
        "--freeze-embeddings",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep the token embedding / tied LM head fixed (default: frozen from scratch, trained when fine-tuning)",
    )
    p.add_argument(
        "--image-shift",
        type=int,
        help="train-time random image shift in pixels (default: 4 from scratch, 0 fine-tuning)",
    )
    p.add_argument(
        "--execute-rows",
        type=int,
        help="chunk rows a rollout of this checkpoint executes before it re-plans, saved with it "
        "(default: 20 from scratch, one second when fine-tuning; `wall-studio eval --horizon` overrides)",
    )
    p.add_argument(
        "--action-stats",
        choices=("rows", "pooled"),
        help="normalise action targets with q01/q99 pooled over the chunk rows (default, as the released "
        "normaliser does) or per chunk row (not with a released --init)",
    )
    p.add_argument(
        "--action-clip",
        type=float,
        help="clamp of the normalised action targets, in units of their q01..q99 half-range (default 1.5)",
    )
    p.add_argument(
        "--rotation-clip",
        type=float,
        help="clamp of both arms' 6D rotation targets alone (default: --action-clip)",
    )
    p.add_argument("--batch-size", type=int, help="samples per step and process (default 8)")
    p.add_argument("--warmup-steps", type=int, help="linear warm-up steps (default 10%% of the steps, at most 100)")
    p.add_argument("--seed", type=int, help="seed of data order, noise and init (default 0)")
    p.add_argument(
        "--ema-decay",
        type=float,
        help="keep an exponential moving average of the weights with this decay in every checkpoint; "
        "rollouts and exports then use it (default: 0.998 from scratch, 0 = off when fine-tuning)",
    )
    p.add_argument("--flow-only", action="store_const", const=True, help="ablation: drop the action-token CE")
    p.add_argument(
        "--stop-gradient", action="store_const", const=True, help="ablation: the flow loss does not reach the VL expert"
    )
    p.add_argument("--tokenizer", help="rvq | fast (fitted on the data) or a saved tokenizer folder (default rvq)")
    p.add_argument("--tokenizer-steps", type=int, help="RVQ tokenizer training steps (default 500)")
    p.add_argument(
        "--loss",
        choices=("action", "velocity"),
        help="flow loss space: on the recovered action (the report's) or on the velocity "
        "(default: velocity from scratch, action when fine-tuning)",
    )
    p.add_argument("--mm-ratio", type=float, help="multimodal share of the draws (default 0.1: 9:1)")
    p.add_argument("--log-every", type=int, help="metrics line every K steps (default 1)")
    p.add_argument("--grad-share-every", type=int, help="gradient-share analysis every K steps (default 50; 0 off)")
    p.add_argument("--device", help="auto | cpu | cuda (default auto)")
    p.add_argument(
        "--fsdp",
        choices=FSDP_CHOICES,
        help="under torchrun, shard the model with FSDP2 (default auto: on GPUs; CPU runs replicate it)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.epilog = (
        "Recipes: without --init, training starts from scratch (lr 1e-3, the token embedding and tied LM "
        "head frozen, 4 px random image shifts, the flow loss on the velocity, rollouts re-plan every 20 "
        "chunk rows and act with a 0.998 moving average of the weights); with --init it fine-tunes (the "
        "report's lr 5e-5 and action-space loss, nothing frozen, no shifts, one-second chunks executed "
        "whole, no average). --lr, --[no-]freeze-embeddings, --image-shift, --loss, --execute-rows and "
        "--ema-decay override the recipe."
    )
    return p


def given_options(args: argparse.Namespace) -> dict[str, Any]:
    """TrainConfig fields the user set explicitly."""
    skip = {"resume", "no_progress", "func", "command", "suite", "data_root", "robot"}
    out: dict[str, Any] = {}
    for key, value in vars(args).items():
        if key in skip or value is None:
            continue
        name = _RENAMES.get(key, key)
        out[name] = tuple(value) if name == "datasets" else value
    return out


def suite_datasets(suites: list[str], data_root: str | None, robot: str | None) -> tuple[str, ...]:
    """The recorded dataset folders of every task in ``suites`` (``DATA_ROOT/<robot>_<task>``)."""
    from pathlib import Path

    import sim
    from sim.errors import SimError

    if not data_root:
        raise PolicyError("--suite needs --data-root DIR: the folder holding the suite's datasets")
    robot = robot or "aloha"
    try:
        tasks = list(dict.fromkeys(t for s in suites for t in sim.suite_tasks(s)))
    except SimError as exc:
        raise PolicyError(str(exc)) from None
    folders = [Path(data_root) / f"{robot}_{t}" for t in tasks]
    missing = [f.name for f in folders if not (f / "meta" / "info.json").is_file()]
    if missing:
        raise PolicyError(
            f"--suite {' '.join(suites)}: no recorded dataset for {', '.join(missing)} under "
            f"{data_root}; record them with `wall-studio demos --suite {suites[0]} --root {data_root}"
            f" --robot {robot}`"
        )
    return tuple(str(f) for f in folders)


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, dict[str, Any]]:
    given = given_options(args)
    if getattr(args, "suite", None):
        given["datasets"] = tuple(given.get("datasets", ())) + suite_datasets(args.suite, args.data_root, args.robot)
    if args.resume and "datasets" not in given:
        # Resume needs only --out: the saved config supplies the rest.
        from policy.train import resume_state

        found = resume_state.latest_checkpoint(given["out"])
        if found is None:
            raise PolicyError(f"--resume: {given['out']} has no checkpoint yet; give --dataset to start it")
        saved = resume_state.open_checkpoint(found).meta["train_config"]
        return TrainConfig.from_dict({**saved, "out": given["out"]}), given
    if "datasets" not in given:
        raise PolicyError("give at least one --dataset DIR")
    return TrainConfig(**given), given


def run_from_args(args: argparse.Namespace) -> int:
    from policy.train.trainer import train

    config, given = config_from_args(args)
    summary = train(config, resume=args.resume, given=given, progress=not args.no_progress)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary, indent=2))
    return 0


def add_train_parser(sub) -> argparse.ArgumentParser:
    """``wall-studio train``: for a parent command line's subparsers."""
    p = sub.add_parser("train", help="fine-tune Wall-OSS on recorded datasets (also under torchrun)")
    add_train_arguments(p)
    p.set_defaults(func=run_from_args)
    return p


def main(argv: list[str] | None = None, prog: str = "python -m policy.train") -> int:
    from sim.env_defaults import configure_environment

    configure_environment()
    parser = add_train_arguments(argparse.ArgumentParser(prog=prog, description=__doc__))
    args = parser.parse_args(argv)
    try:
        return run_from_args(args)
    except PolicyError as exc:
        print(f"train: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
