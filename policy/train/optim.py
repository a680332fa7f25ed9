"""The fine-tuning optimizer: Muon on the experts' 2-D weights, AdamW on everything else.

Report recipe (§2.2.4): Muon for the 2-D matrices of each expert; AdamW for the visual
embeddings, LM head, norms and biases; gradient clipping at 1.0; cosine schedule with linear
warm-up; fine-tuning peak LR 5e-5 (pretraining 1e-4).

Muon LR choice: torch's ``Muon`` with ``adjust_lr_fn="match_rms_adamw"`` scales each matrix's
update by 0.2·sqrt(max(m, n)), which gives it AdamW's update RMS (Moonshot, "Muon is Scalable for
LLM Training" — the Muon paper the report cites). So Muon reuses the AdamW peak LR and weight
decay, and one schedule drives both. The report does not state weight decay; we use 0.1 for
pretraining (Moonshot's value) and 0.01 for fine-tuning (small datasets, pretrained weights).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch.utils.hooks import RemovableHandle

from policy.errors import PolicyError
from policy.train import collectives
from policy.train.dmuon import DMuon
from policy.train.groups import ParamsLike, as_param_groups, check_disjoint, flat_params
from policy.train.muon_runtime import LocalMuon, MuonRuntime, ReplicatedMuon, local_sq_norm, zero_grads
from policy.train.schedule import WarmupCosine, build_schedulers
from policy.train.state_io import reshard_optimizer_state_

MUON_RUNTIMES: dict[str, Callable[..., MuonRuntime]] = {
    "local": LocalMuon,  # single process
    "replicated": ReplicatedMuon,  # naive: all-reduce grads, every rank orthogonalises every matrix
    "dmuon": DMuon,  # one owner rank per matrix, reduce-to-owner + async broadcast
}


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 5e-5  # AdamW peak LR
    muon_lr: float = 5e-5  # same as AdamW thanks to adjust_lr_fn="match_rms_adamw"
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    momentum: float = 0.95
    nesterov: bool = True
    ns_steps: int = 5
    adjust_lr_fn: str = "match_rms_adamw"
    max_grad_norm: float = 1.0
    warmup_steps: int = 100
    min_lr_ratio: float = 0.1
    runtime: str = "local"

    ADJUST_LR_FNS = ("original", "match_rms_adamw")

    def __post_init__(self) -> None:
        if self.runtime not in MUON_RUNTIMES:
            raise PolicyError(f"unknown Muon runtime {self.runtime!r}; runtimes: {', '.join(MUON_RUNTIMES)}")
        if self.adjust_lr_fn not in self.ADJUST_LR_FNS:
            raise PolicyError(f"unknown adjust_lr_fn {self.adjust_lr_fn!r}; choices: {', '.join(self.ADJUST_LR_FNS)}")
        if min(self.lr, self.muon_lr, self.weight_decay) < 0 or self.max_grad_norm <= 0:
            raise PolicyError("lr, muon_lr and weight_decay must be >= 0 and max_grad_norm > 0")
        if not (0.0 <= self.momentum < 1.0 and all(0.0 <= b < 1.0 for b in self.betas)):
            raise PolicyError(f"momentum and betas must be in [0, 1), got {self.momentum}, {self.betas}")

    def muon_kwargs(self) -> dict[str, Any]:
        return {
            "lr": self.muon_lr,
            "weight_decay": self.weight_decay,
            "momentum": self.momentum,
            "nesterov": self.nesterov,
            "ns_steps": self.ns_steps,
            "adjust_lr_fn": self.adjust_lr_fn,
        }

    def adamw_kwargs(self) -> dict[str, Any]:
        return {"lr": self.lr, "betas": self.betas, "eps": self.eps, "weight_decay": self.weight_decay}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


OPTIM_PRESETS: dict[str, OptimConfig] = {
    "finetune": OptimConfig(),
    "pretrain": OptimConfig(lr=1e-4, muon_lr=1e-4, weight_decay=0.1, warmup_steps=2000),
}


def optim_preset(name: str) -> OptimConfig:
    if name not in OPTIM_PRESETS:
        raise PolicyError(f"unknown optimizer preset {name!r}; presets: {', '.join(sorted(OPTIM_PRESETS))}")
    return OPTIM_PRESETS[name]


class TrainOptimizer:
    """Muon runtime + replicated AdamW, stepped as one. Per training step::

        loss.backward()               # (accumulate micro-batches freely before syncing)
        opt.sync_gradients()          # Muon: runtime-specific; AdamW: all-reduce mean
        opt.clip_grad_norm_(1.0)      # global norm over both sides
        opt.step(); [s.step() for s in schedulers]; opt.zero_grad()

    Under torch.distributed this object does all gradient synchronisation: do not also wrap the
    model in DDP (that would all-reduce the Muon gradients a second time). Start every rank from
    the same weights (``collectives.broadcast_module_``).
    """

    def __init__(
        self, muon: MuonRuntime, adamw: torch.optim.AdamW, group: collectives.ProcessGroup | None = None
    ) -> None:
        self.muon = muon
        self.adamw = adamw
        self.group = group
        self.adamw_params = [p for g in adamw.param_groups for p in g["params"]]

    @property
    def optimizers(self) -> list[torch.optim.Optimizer]:
        """The torch optimizers whose LRs schedules drive (Muon's local one, then AdamW)."""
        return [self.muon.optimizer, self.adamw]

    def sync_gradients(self) -> None:
        self.muon.sync_gradients()
        collectives.agree_on_grads_(self.adamw_params, self.group)
        collectives.allreduce_mean_([p.grad for p in self.adamw_params if p.grad is not None], self.group)

    def clip_grad_norm_(self, max_norm: float) -> torch.Tensor:
        """Clip all synced gradients to a global L2 norm (as ``torch.nn.utils.clip_grad_norm_``); returns it."""
        # AdamW grads are replicated after sync, so their norm is already global.
        adamw_sq = local_sq_norm(self.adamw_params)
        muon_sq = self.muon.grad_sq_norm()
        total = (adamw_sq.to(muon_sq.device) + muon_sq).sqrt()
        params = self.muon.clip_params() + self.adamw_params
        torch.nn.utils.clip_grads_with_norm_([p for p in params if p.grad is not None], max_norm, total)
        return total

    def step(self) -> None:
        self.muon.step()
        self.adamw.step()

    def finish(self) -> None:
        self.muon.finish()

    def install_wait_hooks(self, module: nn.Module) -> list[RemovableHandle]:
        return self.muon.install_wait_hooks(module)

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.muon.zero_grad(set_to_none)
        zero_grads(self.adamw_params, set_to_none)

    def state_dict(self) -> dict[str, Any]:
        return {"muon": self.muon.state_dict(), "adamw": self.adamw.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        missing = {"muon", "adamw"} - set(state)
        if missing:
            raise PolicyError(f"optimizer state lacks {sorted(missing)}; keys: {sorted(state)}")
        self.muon.load_state_dict(state["muon"])
        self.adamw.load_state_dict(state["adamw"])
        for optimizer in self.optimizers:  # FSDP: the saved shards become sharded state again
            reshard_optimizer_state_(optimizer)


def build_optimizer(
    muon_params: ParamsLike,
    adamw_params: ParamsLike,
    config: OptimConfig = OptimConfig(),
    group: collectives.ProcessGroup | None = None,
) -> TrainOptimizer:
    """Muon (runtime ``config.runtime``) over ``muon_params`` and AdamW over ``adamw_params``.

    Either list may hold param-group dicts whose keys override the config (e.g. ``weight_decay=0``
    for norms); the split itself comes from the model (``policy.params``).
    """
    muon_groups = as_param_groups(muon_params, "Muon params")
    adamw_groups = as_param_groups(adamw_params, "AdamW params")
    check_disjoint(("the Muon list", flat_params(muon_groups)), ("the AdamW list", flat_params(adamw_groups)))
    if not flat_params(muon_groups) and not flat_params(adamw_groups):
        raise PolicyError("build_optimizer got no parameters")
    muon = MUON_RUNTIMES[config.runtime](muon_groups, group=group, **config.muon_kwargs())
    adamw = torch.optim.AdamW(adamw_groups, **config.adamw_kwargs())
    return TrainOptimizer(muon, adamw, group)


def build_schedule(
    optimizer: TrainOptimizer, config: OptimConfig, total_steps: int
) -> list[torch.optim.lr_scheduler.LambdaLR]:
    """Warm-up + cosine schedulers for both sides of ``optimizer``."""
    warmup = min(config.warmup_steps, total_steps)
    return build_schedulers(optimizer.optimizers, WarmupCosine(warmup, total_steps, config.min_lr_ratio))


def clip_grad_norm(params: Iterable[torch.Tensor], max_norm: float = 1.0) -> torch.Tensor:
    """Single-process gradient clipping at the report's 1.0 (the distributed form is
    ``TrainOptimizer.clip_grad_norm_``, which accounts for DMuon's owner-only gradients)."""
    return torch.nn.utils.clip_grad_norm_(list(params), max_norm)
