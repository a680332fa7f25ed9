"""The run configuration of ``wall-studio train`` / ``python -m policy.train``: plain frozen data.

It is stored in every checkpoint's ``trainer.json``; ``--resume`` reloads it and refuses CLI values
that would change the run (anything but the fields in ``RESUME_MAY_CHANGE``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from policy.config import FlowConfig, WallOSSConfig
from policy.data.normalize import ACTION_STATS_KINDS
from policy.data.pipeline import ACTION_CLIP, action_bounds
from policy.errors import PolicyError
from policy.train.distributed import FSDP_CHOICES

TOKENIZER_KINDS = ("rvq", "fast")
INIT_STATS = ("release", "dataset")


@dataclass(frozen=True)
class Recipe:
    """Optimisation defaults that depend on where the weights start."""

    lr: float
    freeze_embeddings: bool  # the 150k-row token embedding (and the tied LM head) keep their values
    image_shift: int  # train-time random image translation, pixels
    execute_rows: int | None  # chunk rows a rollout executes before it re-plans; None: one second
    ema_decay: float  # checkpoints' moving average of the weights, which rollouts use; 0: none
    loss: str  # flow loss space: "action" (the report's Action-Space Supervision) or "velocity"


# Fine-tuning a pretrained Wall-OSS / Qwen2.5-VL: the report's learning rate, nothing frozen.
# From scratch (no --init): a 20x larger learning rate; the random token embedding is frozen (it is
# 150k rows of random vectors either way, and its dense gradient and optimizer step cost more than a
# small model's whole forward and backward on a CPU); a few pixels of random shift, since a vision
# tower learning from a few dozen demos otherwise memorises pixel positions. Rollouts of a small
# model from scratch re-plan after 20 of a chunk's 30 rows: pot_lid_covering on 20 held-out layouts
# scored 38.5 / 47.0 / 52.0 / 40.5% executing 5 / 10 / 20 / 30 rows of the same checkpoint.
# From scratch, rollouts act with a 0.998 moving average of the weights. On switch_pressing (2500
# steps, 20 held-out layouts) it scored 47.0 / 65.0 / 74.5% against the same run's own weights'
# 24.0 / 55.0 / 66.5% at steps 1250 / 1875 / 2500 (training seed 1), and 28.5 / 69.0 / 69.5% against
# 17.5 / 40.0 / 72.5% (seed 2): far ahead before the cosine ends, a wash at its end. Fine-tuning keeps
# none: a 4B model's fp32 copy is 17 GB.
# From scratch the flow loss is on the velocity (§4.2's alternative). benchmarks/ablations.py, switch_pressing,
# 50 demos, 6,607 steps, 3 training seeds, 20 held-out layouts: 79.3 +- 2.0% against the action-space loss's
# 61.7 +- 10.4%, higher on every seed; pot_lid_covering (cpu84, 6,400 steps, seed 0): 63.0% against 61.5%
# (58.2 / 52.2% on 60 layouts); seed 1, velocity: 52.5% (51.2% on 60).
# The action-space loss is the velocity loss weighted by (1 - tau)^2 (eq. 9; 0.01 at tau = 0.9), so it all
# but ignores the low-noise end of the path, whose velocity the sampler's last Euler steps follow as much
# as the first: on held-out demos the action loss's first chunk rows miss by a median 6.6 mm / 2.0 deg
# (switch, seeds 0 and 1) and 6.5 mm / 0.7 deg (pot_lid), the velocity loss's by 2.6-3.1 mm / 0.7-0.9 deg
# and 3.6 mm / 0.4 deg (`wall-studio offline-error`). Fine-tuning keeps the report's action-space loss,
# the released model's recipe.
RECIPES = {
    "fine-tune": Recipe(
        lr=5e-5, freeze_embeddings=False, image_shift=0, execute_rows=None, ema_decay=0.0, loss="action"
    ),
    "from-scratch": Recipe(
        lr=1e-3, freeze_embeddings=True, image_shift=4, execute_rows=20, ema_decay=0.998, loss="velocity"
    ),
}


# ``TrainConfig.action_stats``: action targets are normalised with quantiles pooled over the chunk rows; per chunk
# row (``--action-stats rows``, policy.data.normalize) replays pot_lid demos at 95% instead of 60%
# (dataset-replay oracle, 0.1 s latency, targets clamped at 1.0) but trained no better. Seed 0, the
# same demos and steps, 20 held-out layouts, rows against pooled: switch_pressing (6,607 steps)
# 59.0 / 71.5 / 73.5 / 78.5% against 51.5 / 54.5 / 59.5 / 80.5% at steps 1652 / 3304 / 4956 / 6607;
# pot_lid_covering (3,600 steps) 28.5 / 32.5 / 36.5 / 38.5% against 33.0 / 32.5 / 43.5 / 43.5% at
# 900 / 1800 / 2700 / 3600.
# The released checkpoint's LeRobot normaliser pools them too.
@dataclass(frozen=True)
class TrainConfig:
    datasets: tuple[str, ...]
    out: str
    preset: str = "wall-oss-0.5"
    steps: int = 1000
    save_every: int = 500
    init: str | None = None  # a WallOSS / training checkpoint, a released Wall-OSS-0.5 or a Qwen2.5-VL folder
    init_stats: str = "release"  # with a released --init: start from its q01/q99 ("release") or the data's ("dataset")
    lr: float | None = None  # peak LR of AdamW and Muon (match_rms_adamw scaling); None: the recipe's
    freeze_embeddings: bool | None = None  # None: the recipe's (frozen from scratch)
    image_shift: int | None = None  # None: the recipe's (4 px from scratch, 0 fine-tuning)
    execute_rows: int | None = None  # rollouts' rows per chunk, saved in checkpoints; None: the recipe's
    batch_size: int = 8  # per process
    warmup_steps: int | None = None  # None: 10% of the steps, at most 100
    weight_decay: float = 0.01
    max_grad_norm: float = 1.0
    ema_decay: float | None = None  # checkpoints' weight average, which inference uses; 0: off; None: the recipe's
    action_stats: str = "pooled"  # action quantiles over the chunk rows, or per chunk "rows" (measured: above)
    action_clip: float = ACTION_CLIP  # clamp of the normalised action targets (policy.data.pipeline)
    rotation_clip: float | None = None  # clamp of both arms' 6D rotation targets; None: action_clip
    seed: int = 0
    flow_only: bool = False  # ablation: no action-token CE
    stop_gradient: bool = False  # ablation: flow loss does not reach the VL expert
    tokenizer: str = "rvq"  # "rvq" | "fast" (fitted on the data) or a saved tokenizer folder
    tokenizer_steps: int = 500  # RVQ training steps when fitting one
    loss: str | None = None  # "action" (Action-Space Supervision) | "velocity"; None: the recipe's
    mm_ratio: float = 0.1  # multimodal share of the draws (the report's 9:1)
    log_every: int = 1
    grad_share_every: int = 50  # 0: off
    device: str = "auto"
    fsdp: str = "auto"  # FSDP2 under torchrun: "auto" (on GPUs), "on", "off"

    RESUME_MAY_CHANGE: ClassVar[tuple[str, ...]] = ("save_every", "log_every", "grad_share_every", "device")

    def __post_init__(self) -> None:
        # Unset recipe fields take the recipe's value, so a saved config holds what actually ran.
        recipe = RECIPES[self.recipe]
        for name in ("lr", "freeze_embeddings", "image_shift", "execute_rows", "ema_decay", "loss"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, getattr(recipe, name))
        if self.action_stats not in ACTION_STATS_KINDS:
            raise PolicyError(f"unknown action_stats {self.action_stats!r}; choices: {', '.join(ACTION_STATS_KINDS)}")
        action_bounds(self.action_clip, self.rotation_clip)  # raises on a bad bound
        if self.image_shift < 0:
            raise PolicyError(f"image_shift must be >= 0 pixels, got {self.image_shift}")
        if self.execute_rows is not None and self.execute_rows < 1:
            raise PolicyError(f"execute_rows must be >= 1 chunk rows, got {self.execute_rows}")
        if not self.datasets:
            raise PolicyError("training needs at least one dataset (--dataset DIR)")
        if self.preset not in WallOSSConfig.presets():
            raise PolicyError(f"unknown preset {self.preset!r}; presets: {', '.join(WallOSSConfig.presets())}")
        if self.loss not in FlowConfig.LOSSES:
            raise PolicyError(f"unknown loss {self.loss!r}; choices: {', '.join(FlowConfig.LOSSES)}")
        positive = {
            "steps": self.steps,
            "save_every": self.save_every,
            "batch_size": self.batch_size,
            "log_every": self.log_every,
            "tokenizer_steps": self.tokenizer_steps,
        }
        bad = [f"{k}={v}" for k, v in positive.items() if v < 1]
        if bad or self.lr <= 0 or self.max_grad_norm <= 0 or self.grad_share_every < 0:
            raise PolicyError(
                f"need positive steps/save_every/batch_size/log_every/tokenizer_steps, lr and "
                f"max_grad_norm, and grad_share_every >= 0; got {', '.join(bad) or 'a bad lr/clip'}"
            )
        if not 0.0 <= self.ema_decay < 1.0:
            raise PolicyError(f"ema_decay must lie in [0, 1) (0: off), got {self.ema_decay}")
        if not 0.0 <= self.mm_ratio <= 1.0:
            raise PolicyError(f"mm_ratio must lie in [0, 1], got {self.mm_ratio}")
        if self.warmup_steps is not None and not 0 <= self.warmup_steps <= self.steps:
            raise PolicyError(f"warmup_steps must lie in [0, steps={self.steps}], got {self.warmup_steps}")
        if self.init_stats not in INIT_STATS:
            raise PolicyError(f"unknown init_stats {self.init_stats!r}; choices: {', '.join(INIT_STATS)}")
        if self.fsdp not in FSDP_CHOICES:
            raise PolicyError(f"unknown fsdp mode {self.fsdp!r}; choices: {', '.join(FSDP_CHOICES)}")
        if self.flow_only and self.stop_gradient:
            raise PolicyError("--flow-only and --stop-gradient are separate ablations; pick one")

    @property
    def warmup(self) -> int:
        return self.warmup_steps if self.warmup_steps is not None else min(100, self.steps // 10)

    @property
    def recipe(self) -> str:
        """``fine-tune`` with an ``--init``, ``from-scratch`` without (see :data:`RECIPES`)."""
        return "fine-tune" if self.init else "from-scratch"

    @property
    def strategy(self) -> str:
        """The report's co-training strategy name (§5.1)."""
        return "flow-only" if self.flow_only else "stop-gradient" if self.stop_gradient else "co-training"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise PolicyError(f"unknown train-config keys {unknown}; keys: {', '.join(sorted(names))}")
        # Saved before averaging existed, or before the loss followed the recipe: no average, the action loss.
        data = {"ema_decay": 0.0, "loss": "action", **data}
        return cls(**{**data, "datasets": tuple(data["datasets"])})

    def resumed_with(self, given: dict[str, Any]) -> TrainConfig:
        """This (saved) config with the CLI's explicitly given values, which must not change the run."""
        clash = {
            k: (getattr(self, k), v)
            for k, v in given.items()
            if k not in self.RESUME_MAY_CHANGE and k != "out" and _norm(getattr(self, k)) != _norm(v)
        }
        if clash:
            detail = ", ".join(f"{k}: saved {a!r}, given {b!r}" for k, (a, b) in clash.items())
            raise PolicyError(f"--resume continues the saved run; these options differ from it: {detail}")
        # ``out`` is where the run is now: a run folder that was moved resumes where it lies.
        keep = (*self.RESUME_MAY_CHANGE, "out")
        return dataclasses.replace(self, **{k: v for k, v in given.items() if k in keep})

    def model_config(self, base: WallOSSConfig) -> WallOSSConfig:
        """``base`` with this run's loss and ablation switches."""
        return base.replace(
            flow=dataclasses.replace(base.flow, loss=self.loss),
            loss=dataclasses.replace(base.loss, flow_only=self.flow_only, stop_gradient=self.stop_gradient),
        )


def _norm(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value
