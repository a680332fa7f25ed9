"""What a training job runs: :class:`TrainJobSpec` (as the browser or CLI asks for it, bounds-checked)
and the trainer command line it becomes.

A job runs ``python -m policy.train`` (Wall-OSS) or ``python -m policy.train.baseline`` (LeRobot ACT);
dataset and init paths are names under the data dir that cannot leave it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from app.errors import AppError, safe_child

# Sane bounds for what a browser may launch: beyond them a typo (an extra zero or five) starts a run that
# never ends or cannot fit in memory.
MAX_STEPS = 1_000_000
MAX_BATCH = 1024
MIN_LR, MAX_LR = 1e-8, 1.0
MAX_MINUTES = 7 * 24 * 60  # a week: time budgets and intervals beyond it are typos
MAX_EVAL_EPISODES = 100

# Which trainer a job runs: the module ``python -m`` starts.
POLICIES = ("wall-oss", "act")
TRAINER_MODULES = {"wall-oss": "policy.train", "act": "policy.train.baseline"}


def _check_int(what: str, value, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise AppError(f"{what} must be a whole number, got {value!r}")
    if not lo <= value <= hi:
        raise AppError(f"{what} must be between {lo:,} and {hi:,}, got {int(value):,}")


def _check_lr(value, typical: str) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (MIN_LR <= value <= MAX_LR):
        raise AppError(f"learning rate must be between {MIN_LR:g} and {MAX_LR:g}, got {value!r} ({typical})")


def _check_minutes(what: str, value, lo: float = 0.0) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
        raise AppError(f"{what} must be a number of minutes, got {value!r}")
    if not lo <= value <= MAX_MINUTES:
        raise AppError(f"{what} must be between {lo:g} and {MAX_MINUTES:,} minutes, got {value:g}")


@dataclass(frozen=True)
class TrainJobSpec:
    """A training job as the browser (or CLI) asks for it; datasets are names under the data dir."""

    datasets: tuple[str, ...]
    name: str = ""  # "" -> "<preset>-<time>"
    preset: str = "debug"
    steps: int = 1000
    lr: float | None = None  # None: the trainer's (Wall-OSS: its recipe's, 1e-3 from scratch, 5e-5 with an init)
    batch_size: int = 8
    save_every: int = 500
    init: str | None = None  # a checkpoint folder under the data dir (relative path) or absolute path
    init_stats: str = "release"  # a released Wall-OSS-0.5 init: its q01/q99 ("release") or the data's ("dataset")
    strategy: str = "co-training"  # co-training | flow-only | stop-gradient
    tokenizer: str = "rvq"  # rvq | fast
    loss: str | None = None  # action | velocity; None: the recipe's (velocity from scratch, action with an init)
    mm_ratio: float = 0.1
    grad_share_every: int = 50
    seed: int = 0
    extra: tuple[str, ...] = field(default_factory=tuple)  # further trainer options, verbatim
    # The trainer: Wall-OSS (policy.train) or LeRobot's ACT as a baseline (policy.train.baseline, which
    # trains from scratch and uses steps / batch size / lr / seed plus the two ACT-only fields below).
    policy: str = "wall-oss"
    minutes: float | None = None  # ACT: wall-clock budget; the run stops (and saves) at it or at ``steps``
    save_every_minutes: float | None = None  # ACT: a checkpoint every N minutes (it has no step interval)
    # Evaluate during training: each newest checkpoint on held-out layouts (seeds 0..eval_episodes-1).
    eval_task: str | None = None  # None: off
    eval_episodes: int = 10
    eval_every_minutes: float = 5.0  # at least this long between two evaluations of a running job
    eval_max_steps: int | None = None  # None: the task's own episode limit
    eval_robot: str = ""  # filled in at launch from the datasets' robot
    eval_fps: int = 0  # filled in at launch from the datasets' fps (the rate the chunks were trained at)

    STRATEGIES = ("co-training", "flow-only", "stop-gradient")
    POLICIES = POLICIES

    def __post_init__(self) -> None:
        if not self.datasets:
            raise AppError("choose at least one dataset")
        if self.policy not in POLICIES:
            raise AppError(f"unknown policy {self.policy!r}; choices: {', '.join(POLICIES)}")
        self._check_eval()
        if self.policy == "act":
            self._check_act()
            return
        if self.minutes is not None or self.save_every_minutes is not None:
            raise AppError(
                "a time budget and save-every-minutes are ACT options; a Wall-OSS run stops at Steps "
                "and saves every Save every steps"
            )
        if self.strategy not in self.STRATEGIES:
            raise AppError(f"unknown strategy {self.strategy!r}; choices: {', '.join(self.STRATEGIES)}")
        if self.init_stats not in ("release", "dataset"):
            raise AppError(f"init stats must be release or dataset, got {self.init_stats!r}")
        if self.tokenizer not in ("rvq", "fast") or self.loss not in (None, "action", "velocity"):
            raise AppError("tokenizer must be rvq or fast, loss action or velocity")
        _check_int("steps", self.steps, 1, MAX_STEPS)
        _check_int("batch size", self.batch_size, 1, MAX_BATCH)
        _check_int("save every", self.save_every, 1, MAX_STEPS)
        _check_lr(self.lr, "fine-tuning typically uses 1e-5 to 1e-4")
        if self.save_every > self.steps:
            raise AppError(
                f"save every ({self.save_every}) is more than steps ({self.steps}); "
                f"set it to {self.steps} or less (the last step is always saved)"
            )

    def _check_act(self) -> None:
        # The baseline trains LeRobot's ACT from scratch on the Wall Studio data pipeline: the Wall-OSS
        # options would be silently ignored, so the ones a user could expect to matter are refused.
        if self.init:
            raise AppError(
                "ACT trains from scratch (no pretrained backbone can be downloaded); "
                "set Init checkpoint to (none) or choose Wall-OSS"
            )
        if self.strategy != "co-training" or self.tokenizer != "rvq" or self.loss is not None:
            raise AppError("strategy, action tokenizer and flow loss are Wall-OSS options; ACT has none of them")
        _check_int("steps", self.steps, 1, MAX_STEPS)
        _check_int("batch size", self.batch_size, 1, MAX_BATCH)
        _check_lr(self.lr, "ACT typically uses 1e-5 to 1e-4")
        if self.minutes is not None:
            _check_minutes("time budget", self.minutes, lo=0.01)
        if self.save_every_minutes is not None:
            _check_minutes("save every (minutes)", self.save_every_minutes, lo=0.01)

    def _check_eval(self) -> None:
        if self.eval_task is None:
            return
        import sim

        if self.eval_task not in sim.task_names():
            raise AppError(f"unknown evaluation task {self.eval_task!r}; tasks: {', '.join(sim.task_names())}")
        _check_int("held-out episodes", self.eval_episodes, 1, MAX_EVAL_EPISODES)
        _check_minutes("evaluation interval", self.eval_every_minutes)
        if self.eval_max_steps is not None:
            _check_int("evaluation episode steps", self.eval_max_steps, 1, MAX_STEPS)

    @property
    def module(self) -> str:
        return TRAINER_MODULES[self.policy]

    @property
    def default_name(self) -> str:
        return f"{self.preset if self.policy == 'wall-oss' else self.policy}-{time.strftime('%Y%m%d-%H%M%S')}"

    @property
    def grad_share_interval(self) -> int:
        """Steps between gradient-share points; a run shorter than the interval gets one point, at its last step."""
        return min(self.grad_share_every, self.steps) if self.grad_share_every > 0 else 0

    def _lr_args(self) -> list[str]:
        return [] if self.lr is None else ["--lr", repr(self.lr)]

    def _loss_args(self) -> list[str]:
        return [] if self.loss is None else ["--loss", self.loss]

    def trainer_args(self, data_dir: Path, run_dir: Path) -> list[str]:
        args: list[str] = []
        for d in self.datasets:
            args += ["--dataset", str(safe_child(data_dir, d, "dataset"))]
        if self.policy == "act":
            args += [
                "--out",
                str(run_dir),
                "--policy",
                "act",
                "--steps",
                str(self.steps),
                "--batch-size",
                str(self.batch_size),
                "--seed",
                str(self.seed),
                *self._lr_args(),
            ]
            if self.minutes is not None:
                args += ["--minutes", repr(float(self.minutes))]
            if self.save_every_minutes is not None:
                args += ["--save-every-minutes", repr(float(self.save_every_minutes))]
            return args + list(self.extra)
        args += [
            "--out",
            str(run_dir),
            "--preset",
            self.preset,
            "--steps",
            str(self.steps),
            *self._lr_args(),
            "--batch-size",
            str(self.batch_size),
            "--save-every",
            str(self.save_every),
            "--tokenizer",
            self.tokenizer,
            *self._loss_args(),
            "--mm-ratio",
            repr(self.mm_ratio),
            "--grad-share-every",
            str(self.grad_share_interval),
            "--seed",
            str(self.seed),
            "--no-progress",
        ]
        if self.init:
            args += ["--init", str(resolve_init(data_dir, self.init)), "--init-stats", self.init_stats]
        if self.strategy == "flow-only":
            args.append("--flow-only")
        elif self.strategy == "stop-gradient":
            args.append("--stop-gradient")
        return args + list(self.extra)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def dataset_recording(data_dir: Path, names: tuple[str, ...]) -> tuple[str, int]:
    """The robot and fps the datasets were recorded with (from ``meta/info.json``); evaluating a job's
    checkpoints needs one of each, since the policy's chunks are rows at that rate for that robot."""
    robots, rates = {}, {}
    for name in names:
        info_path = safe_child(data_dir, name, "dataset") / "meta" / "info.json"
        try:
            info = json.loads(info_path.read_text())
        except FileNotFoundError:
            raise AppError(
                f"dataset {name!r} has no meta/info.json under {data_dir}; "
                "evaluate during training needs the datasets' robot"
            ) from None
        except (OSError, json.JSONDecodeError) as exc:
            raise AppError(f"dataset {name!r}: meta/info.json is unreadable ({exc})") from None
        robots[name], rates[name] = str(info.get("robot_type") or ""), int(info.get("fps") or 0)
    if len(set(robots.values())) != 1 or not next(iter(robots.values())):
        raise AppError(
            "evaluate during training needs datasets recorded on one robot; these are "
            + ", ".join(f"{n}: {r or 'unknown'}" for n, r in robots.items())
        )
    if len(set(rates.values())) != 1:
        raise AppError(
            "evaluate during training needs datasets recorded at one fps; these are "
            + ", ".join(f"{n}: {r}" for n, r in rates.items())
        )
    return next(iter(robots.values())), next(iter(rates.values()))


def resolve_init(data_dir: Path, init: str) -> Path:
    """An init checkpoint given relative to the data dir must stay inside it."""
    path = Path(init)
    if path.is_absolute():
        return path
    full = (data_dir / path).resolve()
    if not full.is_relative_to(data_dir.resolve()):
        raise AppError(f"init checkpoint {init!r} leaves the data folder")
    if not full.is_dir():
        raise AppError(f"init checkpoint {init!r} is not a folder under {data_dir}")
    return full
