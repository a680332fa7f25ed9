"""Which rank owns which Muon matrix: Longest-Processing-Time-first balancing.

DMuon runs each matrix's Newton–Schulz orthogonalisation on exactly one rank. The slowest rank
bounds the step, so matrices are dealt out greedily, largest cost first, each to the rank with the
least work so far (Graham's LPT rule: makespan within 4/3 of optimal).
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence

from policy.errors import PolicyError


def newton_schulz_cost(shape: Sequence[int]) -> int:
    """Relative cost of orthogonalising an (m, n) matrix: m·n·min(m, n) multiply-adds per NS step.

    Each step forms the (k, k) Gram matrix of the shorter side k = min(m, n) and multiplies it back,
    so every matmul is O(m·n·k).
    """
    if len(shape) != 2:
        raise PolicyError(f"Newton–Schulz cost needs a 2-D shape, got {tuple(shape)}")
    m, n = int(shape[0]), int(shape[1])
    return m * n * min(m, n)


def assign_owners_lpt(costs: Sequence[float], world_size: int) -> list[int]:
    """Owner rank of each item; deterministic (ties go to the lower index, then the lower rank).

    Every rank computes the same assignment from the same shapes, so no communication is needed.
    """
    if world_size < 1:
        raise PolicyError(f"world_size must be >= 1, got {world_size}")
    if any(c < 0 for c in costs):
        raise PolicyError("LPT costs must be non-negative")
    order = sorted(range(len(costs)), key=lambda i: (-costs[i], i))
    loads = [(0.0, rank) for rank in range(world_size)]  # min-heap of (load, rank)
    owners = [0] * len(costs)
    for i in order:
        load, rank = heapq.heappop(loads)
        owners[i] = rank
        heapq.heappush(loads, (load + costs[i], rank))
    return owners


def rank_loads(costs: Sequence[float], owners: Sequence[int], world_size: int) -> list[float]:
    """Total cost each rank carries under an assignment."""
    loads = [0.0] * world_size
    for cost, owner in zip(costs, owners, strict=True):
        loads[owner] += cost
    return loads
