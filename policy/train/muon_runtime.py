"""How Muon runs across ranks: the interface, plus the single-process and naive replicated runtimes.

A runtime owns the Muon matrices' gradient synchronisation and update. The trainer calls, per step:
``sync_gradients()`` → (optional clipping with ``grad_sq_norm()`` / ``clip_params()``) → ``step()``.
``optimizer`` is the local ``torch.optim.Muon`` that LR schedules drive.
"""

from __future__ import annotations

from typing import Any, Protocol

import torch
from torch import nn
from torch.utils.hooks import RemovableHandle

from policy.errors import PolicyError
from policy.train import collectives
from policy.train.groups import ParamsLike, as_param_groups, check_matrices, flat_params


class MuonRuntime(Protocol):
    optimizer: torch.optim.Optimizer
    params: list[torch.Tensor]

    def sync_gradients(self) -> None: ...
    def grad_sq_norm(self) -> torch.Tensor: ...
    def clip_params(self) -> list[torch.Tensor]: ...
    def step(self) -> None: ...
    def finish(self) -> None: ...
    def install_wait_hooks(self, module: nn.Module) -> list[RemovableHandle]: ...
    def zero_grad(self, set_to_none: bool = True) -> None: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def local_sq_norm(params: list[torch.Tensor], device: torch.device | None = None) -> torch.Tensor:
    """Squared L2 norm of the grads present on this rank (0 on ``device`` when there are none)."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros((), device=device or (params[0].device if params else torch.device("cpu")))
    return torch.nn.utils.get_total_norm(grads, norm_type=2.0).square()


def zero_grads(params: list[torch.Tensor], set_to_none: bool) -> None:
    for p in params:
        if set_to_none:
            p.grad = None
        elif p.grad is not None:
            p.grad.zero_()


def _check_format(state: dict[str, Any], expected: str) -> None:
    if state.get("format") != expected:
        raise PolicyError(f"optimizer state has format {state.get('format')!r}; this runtime reads {expected!r}")


class LocalMuon:
    """Single-process Muon: torch's optimizer as is."""

    FORMAT = "muon-local-v1"

    def __init__(self, params: ParamsLike, group: collectives.ProcessGroup | None = None, **muon_kwargs: Any) -> None:
        groups = as_param_groups(params, "Muon params")
        self.params = flat_params(groups)
        check_matrices(self.params, "Muon")
        if collectives.is_distributed(group):
            raise PolicyError(
                "the 'local' Muon runtime is single-process; use 'dmuon' or 'replicated' under torch.distributed"
            )
        self.optimizer = torch.optim.Muon(groups, **muon_kwargs)

    def sync_gradients(self) -> None:
        pass

    def grad_sq_norm(self) -> torch.Tensor:
        return local_sq_norm(self.params)

    def clip_params(self) -> list[torch.Tensor]:
        return self.params

    def step(self) -> None:
        self.optimizer.step()

    def finish(self) -> None:
        pass

    def install_wait_hooks(self, module: nn.Module) -> list[RemovableHandle]:
        return []

    def zero_grad(self, set_to_none: bool = True) -> None:
        zero_grads(self.params, set_to_none)

    def state_dict(self) -> dict[str, Any]:
        return {"format": self.FORMAT, "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _check_format(state, self.FORMAT)
        self.optimizer.load_state_dict(state["optimizer"])


class ReplicatedMuon(LocalMuon):
    """Naive distributed Muon (the benchmark baseline): all-reduce every gradient, every rank runs
    Newton–Schulz on every matrix. Correct, but the optimizer work does not shrink with more ranks."""

    FORMAT = "muon-replicated-v1"

    def __init__(self, params: ParamsLike, group: collectives.ProcessGroup | None = None, **muon_kwargs: Any) -> None:
        groups = as_param_groups(params, "Muon params")
        self.params = flat_params(groups)
        check_matrices(self.params, "Muon")
        self.group = group
        self.optimizer = torch.optim.Muon(groups, **muon_kwargs)

    def sync_gradients(self) -> None:
        collectives.agree_on_grads_(self.params, self.group)
        collectives.allreduce_mean_([p.grad for p in self.params if p.grad is not None], self.group)
