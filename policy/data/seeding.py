"""Per-worker, per-rank seeds for DataLoader workers.

Forked workers inherit the parent's Python and NumPy global RNG state, so without reseeding every
worker (and every rank) would apply the same "random" augmentations. Seeds are derived with
NumPy's ``SeedSequence`` from (base seed, rank, worker id, epoch): distinct for every combination,
reproducible for the same one.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Callable

import numpy as np
import torch

from policy.errors import PolicyError


def worker_seed(base_seed: int, rank: int, worker_id: int, epoch: int = 0) -> int:
    """A 64-bit seed unique to (base_seed, rank, worker_id, epoch)."""
    if min(base_seed, rank, worker_id, epoch) < 0:
        raise PolicyError(
            f"seed parts must be >= 0, got seed {base_seed}, rank {rank}, worker {worker_id}, epoch {epoch}"
        )
    return int(np.random.SeedSequence([base_seed, rank, worker_id, epoch]).generate_state(1, np.uint64)[0])


def seed_everything(seed: int) -> None:
    """Seed Python's ``random``, NumPy's global generator and torch from one 64-bit seed."""
    random.seed(seed)
    np.random.seed(np.random.SeedSequence(seed).generate_state(4))  # legacy seeding takes 32-bit words
    torch.manual_seed(seed)


def _init_worker(worker_id: int, *, base_seed: int, rank: int, epoch: int) -> None:
    seed_everything(worker_seed(base_seed, rank, worker_id, epoch))


def worker_init_fn(base_seed: int, rank: int = 0, epoch: int = 0) -> Callable[[int], None]:
    """``DataLoader(worker_init_fn=...)``; build a new one per epoch (pass ``epoch``) unless the
    loader uses ``persistent_workers``, so that epochs do not repeat each other's draws."""
    return functools.partial(_init_worker, base_seed=base_seed, rank=rank, epoch=epoch)


def loader_generator(base_seed: int, rank: int = 0) -> torch.Generator:
    """``DataLoader(generator=...)`` for reproducible shuffling/base seeds on this rank."""
    return torch.Generator().manual_seed(worker_seed(base_seed, rank, worker_id=0, epoch=0) & ((1 << 63) - 1))
