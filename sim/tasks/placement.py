"""Seeded placement of props: non-overlapping scatter in a rectangle, shuffled slots."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sim.errors import SimError


def scatter(
    rng: np.random.Generator,
    n: int,
    lo: Sequence[float],
    hi: Sequence[float],
    min_dist: float,
    avoid: Sequence[Sequence[float]] = (),
    tries: int = 300,
    restarts: int = 20,
) -> np.ndarray:
    """(n, 2) points uniformly in the box ``[lo, hi]``, pairwise (and from ``avoid``) at least ``min_dist`` apart.

    Sequential rejection sampling, restarted from scratch when an early choice leaves no room; raises
    when the box is too crowded for ``n`` points.
    """
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    taken = [np.asarray(a[:2], dtype=float) for a in avoid]
    for _ in range(restarts):
        out: list[np.ndarray] = []
        for _ in range(tries):
            if len(out) == n:
                return np.array(out)
            p = rng.uniform(lo_a, hi_a)
            if all(np.linalg.norm(p - q) >= min_dist for q in taken + out):
                out.append(p)
        if len(out) == n:
            return np.array(out)
    raise SimError(f"could not place {n} props {min_dist} m apart in {lo_a.tolist()}..{hi_a.tolist()}")


def jitter(rng: np.random.Generator, points: np.ndarray, scale: float) -> np.ndarray:
    """``points`` moved by up to ``scale`` along each axis."""
    return np.asarray(points, dtype=float) + rng.uniform(-scale, scale, size=np.shape(points))
