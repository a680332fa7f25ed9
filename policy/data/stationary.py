"""Stationary-frame filtering (Wall-OSS report §3.1.3).

Near-stationary frames pair one observation with both zero and non-zero actions and teach the
policy to idle. Actions are normalised with the global statistics (so one threshold means the
same fraction of range on every DoF), then each frame is compared with the LAST KEPT frame — not
its neighbour, so a slow drift that accumulates past the threshold is still kept — and dropped
when no valid dimension moved by at least ``threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policy.data.normalize import NormStats, normalize
from policy.errors import PolicyError

DEFAULT_THRESHOLD = 1e-2  # in normalised units: 0.5% of a DoF's q01..q99 range


@dataclass(frozen=True)
class StationaryResult:
    kept: np.ndarray  # (K,) int64 frame indices, increasing
    dropped: int


def filter_stationary(actions: np.ndarray, stats: NormStats, threshold: float = DEFAULT_THRESHOLD) -> StationaryResult:
    """Kept frame indices of one trajectory ``actions`` (T, D); the first and last frames are always kept."""
    a = np.asarray(actions)
    if a.ndim != 2 or a.shape[0] == 0:
        raise PolicyError(f"stationary filter needs a non-empty (T, D) action array, got shape {a.shape}")
    if threshold < 0:
        raise PolicyError(f"stationary threshold must be >= 0, got {threshold}")
    # Unclipped: motion beyond q01/q99 still counts as motion. Masked DoFs normalise to 0 here.
    z = normalize(a.astype(np.float64), stats, clip=None)  # (T, D)
    last = a.shape[0] - 1
    kept = [0]
    for t in range(1, last):
        if np.abs(z[t] - z[kept[-1]]).max() >= threshold:
            kept.append(t)
    if last > 0:
        kept.append(last)
    return StationaryResult(np.asarray(kept, dtype=np.int64), a.shape[0] - len(kept))
