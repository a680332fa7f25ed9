"""Power sampling over (source, task) groups and a resumable, seeded trajectory sampler (§3.1.3).

Group i with n_i trajectories gets weight w_i = n_i^p (p = 0.5: square-root sampling) and
s_i = N·w_i / Σ_j w_j of the epoch's N trajectory draws: small groups are boosted, large ones keep
more draws in absolute terms. A per-group cap stops one huge group from taking the budget: capped
groups are pinned at the cap and their excess is shared among the rest in proportion to w_i,
repeated until no group exceeds the cap. Integer counts then come from the largest-remainder
method, so they sum to exactly N and never exceed an integer cap.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Hashable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

import numpy as np

from policy.errors import PolicyError

K = TypeVar("K", bound=Hashable)
DEFAULT_POWER = 0.5


def _check_sizes(sizes: Mapping[K, int]) -> None:
    if not sizes:
        raise PolicyError("power sampling needs at least one group")
    bad = {k: n for k, n in sizes.items() if n < 0}
    if bad:
        raise PolicyError(f"group sizes must be >= 0, got {bad}")
    if not any(sizes.values()):
        raise PolicyError("every group is empty")


def power_sampling_shares(
    sizes: Mapping[K, int], total: int, power: float = DEFAULT_POWER, cap: int | None = None
) -> dict[K, float]:
    """Real-valued per-group draw counts s_i (summing to ``total``), with the cap reallocation."""
    _check_sizes(sizes)
    if total < 0:
        raise PolicyError(f"the epoch budget N must be >= 0, got {total}")
    weights = {k: float(n) ** power if n > 0 else 0.0 for k, n in sizes.items()}
    if cap is not None:
        positive = sum(1 for w in weights.values() if w > 0)
        if cap < 0 or cap * positive < total:
            raise PolicyError(f"cap {cap} x {positive} non-empty groups cannot hold N = {total} draws")
    capped: set[K] = set()
    while True:
        budget = total - (cap or 0) * len(capped)
        free_weight = sum(w for k, w in weights.items() if k not in capped)
        shares = {
            k: float(cap) if k in capped else (budget * w / free_weight if free_weight else 0.0)
            for k, w in weights.items()
        }
        over = {k for k, s in shares.items() if cap is not None and k not in capped and s > cap}
        if not over:
            return shares
        capped |= over


def largest_remainder(shares: Mapping[K, float], total: int) -> dict[K, int]:
    """Integers that sum to ``total``: floors, plus one for the largest fractional parts (ties: first key)."""
    floors = {k: math.floor(s + 1e-9) for k, s in shares.items()}  # 1e-9: 12.0 computed as 11.999…
    left = total - sum(floors.values())
    if left < 0 or left > len(shares):
        raise PolicyError(f"shares sum to {sum(shares.values()):.6f}, not N = {total}")
    order = sorted(shares, key=lambda k: -(shares[k] - floors[k]))  # stable: ties keep key order
    for k in order[:left]:
        floors[k] += 1
    return floors


def power_sampling_counts(
    sizes: Mapping[K, int], total: int, power: float = DEFAULT_POWER, cap: int | None = None
) -> dict[K, int]:
    """Per-group trajectory draws for one epoch of ``total`` draws (see module doc)."""
    return largest_remainder(power_sampling_shares(sizes, total, power, cap), total)


# -- the sampler ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeFrames:
    """One trajectory and the frames that may be drawn from it (e.g. those kept by the stationary filter)."""

    episode: int
    frames: np.ndarray  # (F,) int64 frame indices

    @classmethod
    def full(cls, episode: int, length: int) -> EpisodeFrames:
        return cls(episode, np.arange(length, dtype=np.int64))


class Draw(NamedTuple):
    group: Hashable
    episode: int
    frame: int


class TrajectorySampler:
    """Endless, seeded stream of (group, episode, frame) draws, one epoch plan at a time.

    Each epoch draws ``counts[g]`` episodes from group g (cycling through fresh permutations, so
    without replacement until a group is exhausted), shuffles all draws together, and picks one
    eligible frame per draw uniformly. All ranks build the same plan from the same seed and rank r
    takes positions r, r + W, r + 2W, … — disjoint shards of one epoch.

    ``state_dict()`` holds the generator state at the start of the current epoch and the position
    within it; loading it rebuilds the same plan, so a resumed run draws exactly the sequence the
    uninterrupted one would. A DataLoader iterates its sampler ahead of training (prefetch), so
    checkpoint with ``state_dict(position=draws_actually_consumed_this_epoch)``.
    """

    def __init__(
        self,
        groups: Mapping[Hashable, Sequence[EpisodeFrames]],
        counts: Mapping[Hashable, int],
        seed: int,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if set(counts) != set(groups):
            raise PolicyError(f"counts name groups {list(counts)}; the groups are {list(groups)}")
        empty = [g for g, eps in groups.items() if counts[g] > 0 and not any(len(e.frames) for e in eps)]
        if empty:
            raise PolicyError(f"groups {empty} have draws but no episode with eligible frames")
        if not 0 <= rank < world_size:
            raise PolicyError(f"rank {rank} is outside world size {world_size}")
        self.names = list(groups)
        self.episodes = [[e for e in groups[g] if len(e.frames)] for g in self.names]
        self.counts = [int(counts[g]) for g in self.names]
        self.seed, self.rank, self.world_size = int(seed), rank, world_size
        # (n_g,) eligible-frame counts and frame-index sums per group, computed once.
        self._lengths = [np.array([len(e.frames) for e in eps], dtype=np.int64) for eps in self.episodes]
        frame_sums = [np.array([int(e.frames.sum()) for e in eps], dtype=np.int64) for eps in self.episodes]
        ids = [np.array([e.episode for e in eps], dtype=np.int64) for eps in self.episodes]
        self.fingerprint = _fingerprint(self.names, self.counts, ids, self._lengths, frame_sums)
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(self.seed)))
        self.epoch = 0
        self._start_epoch()

    def _start_epoch(self) -> None:
        self._epoch_state = self._rng.bit_generator.state
        self._plan = self._build_plan()  # (N, 3): group index, episode slot, frame
        self.position = 0

    def _build_plan(self) -> np.ndarray:
        chunks = []  # per group: (count, 3) rows of group index, episode slot, eligible-frame count
        for g, (eps, count) in enumerate(zip(self.episodes, self.counts, strict=True)):
            if count == 0:
                continue
            rounds = -(-count // len(eps))
            slots = np.concatenate([self._rng.permutation(len(eps)) for _ in range(rounds)])[:count]
            chunks.append(np.stack([np.full(count, g), slots, self._lengths[g][slots]], axis=1))
        if not chunks:
            return np.zeros((0, 3), dtype=np.int64)
        plan = np.concatenate(chunks)[self._rng.permutation(sum(self.counts))]
        plan[:, 2] = self._rng.integers(0, plan[:, 2])  # a frame position within each draw's episode
        return plan.astype(np.int64)

    def __len__(self) -> int:
        """Draws per epoch on this rank."""
        return len(range(self.rank, len(self._plan), self.world_size))

    def __iter__(self) -> Iterator[Draw]:
        """The rest of the current epoch on this rank; the next iteration starts the next epoch."""
        local = self._plan[self.rank :: self.world_size]
        while self.position < len(local):
            g, s, f = local[self.position]
            self.position += 1
            episode = self.episodes[g][s]
            yield Draw(self.names[g], episode.episode, int(episode.frames[f]))
        self.epoch += 1
        self._start_epoch()

    def state_dict(self, position: int | None = None) -> dict[str, Any]:
        """JSON-able resume state (generator state at epoch start + position in the epoch)."""
        return {
            "seed": self.seed,
            "epoch": self.epoch,
            "position": self.position if position is None else int(position),
            "rng_state": self._epoch_state,
            "rank": self.rank,
            "world_size": self.world_size,
            "fingerprint": self.fingerprint,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        mine = {"seed": self.seed, "rank": self.rank, "world_size": self.world_size, "fingerprint": self.fingerprint}
        differ = {k: (state.get(k), v) for k, v in mine.items() if state.get(k) != v}
        if differ:
            raise PolicyError(f"sampler state does not fit this sampler (saved, current): {differ}")
        self._rng.bit_generator.state = state["rng_state"]
        self.epoch = int(state["epoch"])
        self._start_epoch()
        if not 0 <= state["position"] <= len(self):
            raise PolicyError(f"sampler position {state['position']} is outside this epoch's {len(self)} draws")
        self.position = int(state["position"])


def _fingerprint(names: list[Hashable], counts: list[int], *per_group: list[np.ndarray]) -> str:
    """Hash of the group layout (episode ids, frame counts and frame sums), so a state is never
    resumed against a different dataset."""
    h = hashlib.sha256(json.dumps([[repr(n) for n in names], counts]).encode())
    for arrays in per_group:
        for a in arrays:
            h.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]
