"""DMuon: distributed Muon with one owner rank per matrix (Wall-OSS report §2.2.4).

Per step, for every Muon matrix W with owner rank o(W) (LPT-balanced on Newton–Schulz cost):

1. ``sync_gradients``: ``reduce`` grad(W) to o(W) and divide by the world size (a mean, like DDP).
   Non-owners then drop their grad (``None``): it is a partial sum nobody should read.
2. ``step``: o(W) runs ``torch.optim.Muon`` on the matrices it owns (momentum buffers exist only
   there), so Newton–Schulz runs once per matrix across the job instead of once per rank.
3. The new W is broadcast from o(W), asynchronously, in parameter-registration order (roughly the
   order the next forward reads them). Before W is next read the broadcast must be waited on:
   ``install_wait_hooks(model)`` registers a forward pre-hook on each module holding Muon matrices
   that waits only for that module's matrices, so late layers' broadcasts overlap early layers'
   forward; ``finish()`` waits for everything (called automatically by the next
   ``sync_gradients``/``step``/``state_dict``). Code that reads a matrix outside its module's
   forward (tied weights, EMA copies, evaluation hooks) must call ``finish()`` first.

On NCCL the collectives run on ProcessGroupNCCL's internal stream and ``wait()`` only makes the
current stream wait on it, so the overlap is with GPU compute; on gloo they run on gloo's worker
threads. Both backends are supported; the tensors just need to be on the backend's device.

Checkpoint layout (``state_dict``, one per rank): ``{"format": "dmuon-v1", "world_size": W,
"rank": r, "num_params": P, "owners": [o(W_0), ...], "param_groups": [hyperparameters + "params":
global indices of this group], "state": {global_index: {"momentum_buffer": tensor}} }`` holding
only the matrices rank r owns (global index = position in the flattened Muon param list). Shards
from all ranks can be combined with ``merge_dmuon_shards`` into one world-size-agnostic state
that any DMuon (any world size) loads; a single shard loads only into the same world size.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.hooks import RemovableHandle

from policy.errors import PolicyError
from policy.train import collectives
from policy.train.groups import ParamsLike, as_param_groups, check_matrices, flat_params
from policy.train.muon_runtime import local_sq_norm, zero_grads
from policy.train.owners import assign_owners_lpt, newton_schulz_cost

FORMAT = "dmuon-v1"


class DMuon:
    """Owner-sharded Muon over ``params`` (2-D tensors or param-group dicts) on ``group``."""

    def __init__(self, params: ParamsLike, group: collectives.ProcessGroup | None = None, **muon_kwargs: Any) -> None:
        if not (dist.is_available() and dist.is_initialized()):
            raise PolicyError(
                "DMuon needs torch.distributed initialised (gloo or nccl); use the 'local' runtime otherwise"
            )
        self.groups = as_param_groups(params, "Muon params")
        self.params = flat_params(self.groups)
        check_matrices(self.params, "DMuon")
        self.group = group
        self.rank = dist.get_rank(group)
        self.world_size = dist.get_world_size(group)
        self.owners = assign_owners_lpt([newton_schulz_cost(p.shape) for p in self.params], self.world_size)
        self._src = [dist.get_global_rank(group, o) if group is not None else o for o in self.owners]
        self._index = {id(p): i for i, p in enumerate(self.params)}
        owned_groups = [{**group_, "params": [p for p in group_["params"] if self._owns(p)]} for group_ in self.groups]
        # Empty groups are kept so group i here is group i everywhere (LR schedules, checkpoints).
        self.optimizer = torch.optim.Muon(owned_groups, **muon_kwargs)
        self._pending: dict[int, dist.Work] = {}

    def _owns(self, p: torch.Tensor) -> bool:
        return self.owners[self._index[id(p)]] == self.rank

    @property
    def owned(self) -> list[torch.Tensor]:
        return [p for p in self.params if self._owns(p)]

    # -- step ---------------------------------------------------------------------------------

    def sync_gradients(self) -> None:
        """Reduce every matrix's gradient to its owner and average it there."""
        self.finish()
        collectives.agree_on_grads_(self.params, self.group)
        works = []
        for p, src in zip(self.params, self._src, strict=True):
            if p.grad is not None:
                works.append((p, dist.reduce(p.grad, dst=src, op=dist.ReduceOp.SUM, group=self.group, async_op=True)))
        for p, work in works:
            work.wait()
            if self._owns(p):
                p.grad.div_(self.world_size)
            else:
                p.grad = None

    def grad_sq_norm(self) -> torch.Tensor:
        """Squared L2 norm of all synced Muon gradients (each lives on one rank, so sum across ranks)."""
        device = self.params[0].device if self.params else torch.device("cpu")
        return collectives.allreduce_sum_scalar(local_sq_norm(self.owned, device), self.group)

    def clip_params(self) -> list[torch.Tensor]:
        return self.owned

    def step(self) -> None:
        """Owner-local Muon update, then launch the async broadcasts of every matrix."""
        self.finish()
        self.optimizer.step()
        for p, src in zip(self.params, self._src, strict=True):
            self._pending[id(p)] = dist.broadcast(p.data, src=src, group=self.group, async_op=True)

    def finish(self) -> None:
        """Wait for all outstanding broadcasts (parameters are then identical on every rank)."""
        for work in self._pending.values():
            work.wait()
        self._pending.clear()

    @property
    def pending(self) -> int:
        """Broadcasts launched by the last ``step`` and not yet waited on."""
        return len(self._pending)

    def _wait_for(self, keys: Sequence[int]) -> None:
        for key in keys:
            work = self._pending.pop(key, None)
            if work is not None:
                work.wait()

    def install_wait_hooks(self, module: nn.Module) -> list[RemovableHandle]:
        """Forward pre-hooks that wait for the broadcast of each module's own Muon matrices."""
        handles = []
        for sub in module.modules():
            keys = [id(p) for p in sub.parameters(recurse=False) if id(p) in self._index]
            if keys:
                handles.append(sub.register_forward_pre_hook(lambda _m, _a, keys=keys: self._wait_for(keys)))
        return handles

    def zero_grad(self, set_to_none: bool = True) -> None:
        zero_grads(self.params, set_to_none)

    # -- checkpoints --------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        self.finish()
        inner = self.optimizer.state_dict()
        owned_global = [self._index[id(p)] for p in self.owned_in_group_order()]
        groups = []
        for saved, group_ in zip(inner["param_groups"], self.groups, strict=True):
            hyper = {k: v for k, v in saved.items() if k != "params"}
            groups.append({**hyper, "params": [self._index[id(p)] for p in group_["params"]]})
        return {
            "format": FORMAT,
            "world_size": self.world_size,
            "rank": self.rank,
            "num_params": len(self.params),
            "owners": list(self.owners),
            "param_groups": groups,
            "state": {owned_global[i]: st for i, st in inner["state"].items()},
        }

    def owned_in_group_order(self) -> list[torch.Tensor]:
        """Owned matrices in the order the inner optimizer numbers them."""
        return [p for group_ in self.optimizer.param_groups for p in group_["params"]]

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.finish()
        _check_compatible(state, len(self.params), len(self.groups))
        if state["world_size"] is not None and (
            state["world_size"] != self.world_size or list(state["owners"]) != self.owners
        ):
            raise PolicyError(
                f"DMuon shard saved with world size {state['world_size']} does not match this run's "
                f"{self.world_size} ranks; combine all shards with merge_dmuon_shards() first"
            )
        saved_state = {int(k): v for k, v in state["state"].items()}
        owned = self.owned_in_group_order()
        inner_state = {}
        for local, p in enumerate(owned):
            key = self._index[id(p)]
            if key in saved_state:
                inner_state[local] = saved_state[key]
        inner_groups, local = [], 0
        for saved, group_ in zip(state["param_groups"], self.optimizer.param_groups, strict=True):
            n = len(group_["params"])
            hyper = {k: v for k, v in saved.items() if k != "params"}
            inner_groups.append({**hyper, "params": list(range(local, local + n))})
            local += n
        self.optimizer.load_state_dict({"state": inner_state, "param_groups": inner_groups})


def _check_compatible(state: dict[str, Any], num_params: int, num_groups: int) -> None:
    if state.get("format") != FORMAT:
        raise PolicyError(f"optimizer state has format {state.get('format')!r}; DMuon reads {FORMAT!r}")
    if state["num_params"] != num_params or len(state["param_groups"]) != num_groups:
        raise PolicyError(
            f"DMuon state covers {state['num_params']} matrices in {len(state['param_groups'])} groups; "
            f"this optimizer has {num_params} in {num_groups}"
        )


def merge_dmuon_shards(shards: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One world-size-agnostic DMuon state from every rank's shard (for resuming on another world size)."""
    if not shards:
        raise PolicyError("merge_dmuon_shards needs at least one shard")
    first = shards[0]
    ranks = sorted(s["rank"] for s in shards)
    if ranks != list(range(first["world_size"])):
        raise PolicyError(f"need one shard per rank 0..{first['world_size'] - 1}, got ranks {ranks}")
    state: dict[int, Any] = {}
    for shard in shards:
        _check_compatible(shard, first["num_params"], len(first["param_groups"]))
        state.update({int(k): v for k, v in shard["state"].items()})
    return {**first, "world_size": None, "rank": None, "owners": None, "state": state}
