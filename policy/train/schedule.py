"""Cosine learning-rate schedule with linear warm-up, as a ``LambdaLR`` multiplier.

``WarmupCosine`` is a callable object rather than a closure because ``LambdaLR.state_dict`` saves
an object's ``__dict__`` (and restores it on load) but drops plain functions, so a resumed run
gets the schedule it was saved with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.optim.lr_scheduler import LambdaLR

from policy.errors import PolicyError


@dataclass
class WarmupCosine:
    """lr(step) / peak: (step+1)/warmup for step < warmup, then cosine from 1 down to ``min_ratio``
    at ``total_steps`` (held there after). Step 0 already trains (factor 1/warmup, not 0)."""

    warmup_steps: int
    total_steps: int
    min_ratio: float = 0.0

    def __post_init__(self) -> None:
        if self.warmup_steps < 0 or self.total_steps < 1:
            raise PolicyError(
                f"need warmup_steps >= 0 and total_steps >= 1, got {self.warmup_steps}, {self.total_steps}"
            )
        if self.warmup_steps > self.total_steps:
            raise PolicyError(f"warmup_steps {self.warmup_steps} exceeds total_steps {self.total_steps}")
        if not 0.0 <= self.min_ratio <= 1.0:
            raise PolicyError(f"min_ratio must be in [0, 1], got {self.min_ratio}")

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        decay_steps = max(1, self.total_steps - self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / decay_steps)
        return self.min_ratio + (1.0 - self.min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_schedulers(optimizers: Sequence[torch.optim.Optimizer], schedule: WarmupCosine) -> list[LambdaLR]:
    """One ``LambdaLR`` per optimizer, all driven by the same multiplier (step them together)."""
    return [LambdaLR(opt, lr_lambda=schedule) for opt in optimizers]
