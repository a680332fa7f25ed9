"""Process-group setup for ``python -m policy.train`` alone or under ``torchrun``.

torchrun sets RANK / WORLD_SIZE / LOCAL_RANK; without them the run is single-process. CPU runs use
gloo and plain data parallelism (every rank holds the full model; ``TrainOptimizer`` averages the
gradients and DMuon shards Muon's work). GPU runs use NCCL and FSDP2 ``fully_shard`` with a bf16
``MixedPrecisionPolicy``: FSDP's reduce-scatter is then the gradient sync, so the optimizer gets a
one-rank group and does not average a second time. ``fsdp="on"`` shards CPU runs the same way (gloo),
which is how the FSDP path is tested without a GPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

from policy.errors import PolicyError


@dataclass(frozen=True)
class DistInfo:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    backend: str | None  # None: single process
    shard: bool = False  # FSDP2 asked for (or chosen by "auto" on GPUs)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.backend is not None

    @property
    def fsdp(self) -> bool:
        """FSDP2 sharding: multi-process, on GPUs unless asked for on CPU."""
        return self.distributed and self.shard


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None:
        return default
    try:
        return int(value)
    except ValueError:
        raise PolicyError(f"environment variable {name}={value!r} is not an integer") from None


FSDP_CHOICES = ("auto", "on", "off")


def init_distributed(device: str | None = None, fsdp: str = "auto") -> DistInfo:
    """Join torchrun's process group when launched by it; pick the device (``cuda:LOCAL_RANK`` or cpu).

    ``fsdp``: ``auto`` shards multi-GPU runs and replicates multi-process CPU runs; ``on`` / ``off`` force it.
    """
    if fsdp not in FSDP_CHOICES:
        raise PolicyError(f"unknown fsdp mode {fsdp!r}; choices: {', '.join(FSDP_CHOICES)}")
    world = _env_int("WORLD_SIZE", 1)
    _env_int("RANK", 0)  # a malformed RANK fails here, with its name, not inside init_process_group
    local = _env_int("LOCAL_RANK", 0)
    want_cuda = torch.cuda.is_available() if device in (None, "auto") else device.startswith("cuda")
    if want_cuda and not torch.cuda.is_available():
        raise PolicyError(f"device {device!r} asked for but CUDA is not available; choices: cpu, auto")
    dev = torch.device(f"cuda:{local}" if want_cuda else "cpu")
    if want_cuda:
        torch.cuda.set_device(dev)
    if world <= 1:
        return DistInfo(0, 1, 0, dev, None)
    backend = "nccl" if want_cuda else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, device_id=dev if want_cuda else None)
    shard = fsdp == "on" or (fsdp == "auto" and want_cuda)
    return DistInfo(dist.get_rank(), dist.get_world_size(), local, dev, backend, shard)


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()


def optimizer_group(info: DistInfo) -> dist.ProcessGroup | None:
    """The group the optimizer synchronises over: the world for data parallel, just this rank under
    FSDP (whose reduce-scatter already averaged the gradients)."""
    if info.fsdp:
        return dist.new_subgroups(group_size=1)[0]
    return None


def muon_runtime(info: DistInfo) -> str:
    return "dmuon" if info.distributed and not info.fsdp else "local"


def shard_model(model: nn.Module, info: DistInfo) -> nn.Module:
    """FSDP2: one unit per decoder layer and per vision block, then the root; bf16 compute, fp32 reduce."""
    if not info.fsdp:
        return model
    from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard

    policy = MixedPrecisionPolicy(param_dtype=torch.bfloat16, reduce_dtype=torch.float32)
    for layer in model.model.language_model.layers:
        fully_shard(layer, mp_policy=policy)
    for block in getattr(model.model.visual, "blocks", []):
        fully_shard(block, mp_policy=policy)
    fully_shard(model, mp_policy=policy)
    return model


def mean_across(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Average scalar metrics over ranks (for logging)."""
    if not info.distributed or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=info.device)
    dist.all_reduce(t)
    t /= info.world_size
    return dict(zip(keys, t.tolist(), strict=True))
