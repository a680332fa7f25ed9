"""An exponential moving average of the trained weights: the copy a checkpoint's policy acts with.

A from-scratch run at a high learning rate ends on whichever weights its last noisy steps left; the
average over the last few hundred steps is the usual smoother policy (diffusion-policy practice). The
decay ramps up as ``min(decay, (1 + t) / (10 + t))`` so that the first steps' random weights fade fast.

Only trainable floating-point parameters are averaged; frozen ones (the from-scratch token embedding)
are the model's own. Under FSDP each parameter is a sharded DTensor and so is its average: every rank
averages its own shard, and the trainer gathers the whole average when it saves.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn
from torch.distributed.tensor import DTensor, distribute_tensor

from policy.errors import PolicyError


class WeightEMA:
    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise PolicyError(f"ema_decay must lie in (0, 1), got {decay}")
        self.decay = decay
        self.names = [n for n, p in model.named_parameters() if p.requires_grad and p.is_floating_point()]
        params = dict(model.named_parameters())
        self.params = [params[n] for n in self.names]
        with torch.no_grad():
            self.shadow = [p.detach().float().clone() for p in self.params]
        self.updates = 0

    def rate(self) -> float:
        """This update's decay: small while few updates were made, ``decay`` later."""
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self) -> None:
        torch._foreach_lerp_(self.shadow, [p.detach().float() for p in self.params], 1.0 - self.rate())
        self.updates += 1

    @contextmanager
    def swapped_into(self, model: nn.Module) -> Iterator[nn.Module]:
        """``model`` (this EMA's, or one with the same parameter names) holding the average, then restored."""
        params = dict(model.named_parameters())
        with torch.no_grad():
            backup = [params[n].detach().clone() for n in self.names]
            for name, tensor in zip(self.names, self.shadow, strict=True):
                params[name].copy_(tensor)
        try:
            yield model
        finally:
            with torch.no_grad():
                for name, tensor in zip(self.names, backup, strict=True):
                    params[name].copy_(tensor)

    @torch.no_grad()
    def load_from(self, averaged: nn.Module, updates: int) -> None:
        """Resume: ``averaged`` is the checkpoint's (whole) averaged model, with the same parameter names.
        Under FSDP every rank calls this, in step."""
        params = dict(averaged.named_parameters())
        missing = [n for n in self.names if n not in params]
        if missing:
            raise PolicyError(f"the saved averaged model lacks {len(missing)} trained parameters, e.g. {missing[:3]}")
        for name, tensor in zip(self.names, self.shadow, strict=True):
            whole = params[name].detach().float()
            if isinstance(tensor, DTensor):  # every rank loaded the whole average: keep this rank's shard
                whole = distribute_tensor(whole.to(tensor.device), tensor.device_mesh, tensor.placements)
            tensor.copy_(whole)
        self.updates = updates
