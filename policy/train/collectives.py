"""Small collective helpers shared by the Muon runtimes and the AdamW side.

All of them degrade to no-ops when torch.distributed is not initialised, so single-process code
takes the same path.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.distributed as dist

ProcessGroup = dist.ProcessGroup


def is_distributed(group: ProcessGroup | None = None) -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size(group) > 1


def world_size(group: ProcessGroup | None = None) -> int:
    return dist.get_world_size(group) if dist.is_available() and dist.is_initialized() else 1


def rank(group: ProcessGroup | None = None) -> int:
    return dist.get_rank(group) if dist.is_available() and dist.is_initialized() else 0


def agree_on_grads_(params: Sequence[torch.Tensor], group: ProcessGroup | None = None) -> None:
    """Make ``p.grad is None`` identical on every rank before a per-tensor collective.

    A parameter unused on one rank's micro-batch has no grad there; skipping it on that rank only
    would misalign the collectives and hang. Missing grads become zeros where any rank has one, and
    stay None where no rank does (then the optimizer skips it, as single-process torch does).
    """
    if not params or not is_distributed(group):
        return
    flags = torch.tensor([p.grad is not None for p in params], dtype=torch.int32, device=params[0].device)
    dist.all_reduce(flags, group=group)
    for p, count in zip(params, flags.tolist(), strict=True):
        if count and p.grad is None:
            p.grad = torch.zeros_like(p)


def allreduce_mean_(tensors: Sequence[torch.Tensor], group: ProcessGroup | None = None) -> None:
    """Average tensors in place across ranks (all launched async, then waited)."""
    n = world_size(group)
    if n == 1 or not tensors:
        return
    works = [dist.all_reduce(t, op=dist.ReduceOp.SUM, group=group, async_op=True) for t in tensors]
    for work, t in zip(works, tensors, strict=True):
        work.wait()
        t.div_(n)


def allreduce_sum_scalar(value: torch.Tensor, group: ProcessGroup | None = None) -> torch.Tensor:
    """Sum a 0-d tensor across ranks (returns a new tensor)."""
    out = value.detach().clone()
    if is_distributed(group):
        dist.all_reduce(out, op=dist.ReduceOp.SUM, group=group)
    return out


def broadcast_module_(module: torch.nn.Module, src: int = 0, group: ProcessGroup | None = None) -> None:
    """Copy rank ``src``'s parameters and buffers to every rank (the runtimes assume identical starts)."""
    if not is_distributed(group):
        return
    tensors = [*module.parameters(), *module.buffers()]
    works = [dist.broadcast(t.data, src=src, group=group, async_op=True) for t in tensors]
    for work in works:
        work.wait()
