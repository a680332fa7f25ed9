"""Per-dimension q01/q99 normalisation of actions and proprioception: [q01, q99] maps to [-1, 1].

Action chunks may also carry statistics per chunk row (``NormStats.rows`` > 1, from
:func:`compute_row_stats`): row ``k`` of every chunk is then mapped with the quantiles of row ``k``
alone. A chunk-relative target grows with ``k`` (row 0 is about a tick of motion, row 29 a second's),
so pooled quantiles squeeze the early rows into a sliver of [-1, 1] and clamp the late ones.

Proprioception is clamped to [-1, 1] and action targets to ``policy.data.pipeline.ACTION_CLIP``
(which says what clamping actions costs and why it stays); ``clip=None`` leaves a value unclamped.

Statistics are computed once from the training arrays and saved as JSON beside the checkpoint, so
inference unnormalises with exactly the numbers training used. Dimensions a dataset does not use
(masked DoFs of the shared action schema) get no statistics: they normalise to 0 and unnormalise
to 0, and never influence the quantiles of other dimensions.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch

from policy.errors import PolicyError

FORMAT = "wall-studio/norm-stats-v1"
ACTION_STATS_KINDS = ("pooled", "rows")  # action quantiles over all chunk rows, or per chunk row
DEGENERATE = 1e-8  # a dimension whose q99 - q01 is below this is constant: it maps to 0

Array = TypeVar("Array", np.ndarray, torch.Tensor)


@dataclass(frozen=True)
class NormStats:
    """Quantile bounds per dimension; ``valid[d]`` False marks an unused (masked) DoF.

    With ``rows`` > 1 the bounds are per chunk row and dimension, flattened row-major
    (``rows * dim`` values each); ``valid`` stays per dimension.
    """

    q01: tuple[float, ...]
    q99: tuple[float, ...]
    valid: tuple[bool, ...]
    count: int  # frames the statistics were computed from
    rows: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.rows, int) or self.rows < 1:
            raise PolicyError(f"stats rows must be a positive integer, got {self.rows!r}")
        if not len(self.q01) == len(self.q99) == self.rows * len(self.valid):
            raise PolicyError(
                f"q01/q99 must hold rows x dims = {self.rows} x {len(self.valid)} values, "
                f"got {len(self.q01)} and {len(self.q99)}"
            )
        if any(hi < lo for lo, hi in zip(self.q01, self.q99, strict=True)):
            raise PolicyError("every q99 must be >= its q01")

    @property
    def dim(self) -> int:
        return len(self.valid)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(q01, q99), each (rows, dim)."""
        shape = (self.rows, self.dim)
        return np.reshape(self.q01, shape), np.reshape(self.q99, shape)

    def to_dict(self) -> dict:
        out = {"q01": list(self.q01), "q99": list(self.q99), "valid": list(self.valid), "count": self.count}
        return out | ({"rows": self.rows} if self.rows > 1 else {})

    @classmethod
    def from_dict(cls, data: Mapping, name: str = "stats") -> NormStats:
        missing = {"q01", "q99", "valid", "count"} - set(data)
        if missing:
            raise PolicyError(f"normalisation stats {name!r} lack {sorted(missing)}")
        return cls(
            tuple(float(v) for v in data["q01"]),
            tuple(float(v) for v in data["q99"]),
            tuple(bool(v) for v in data["valid"]),
            int(data["count"]),
            int(data.get("rows", 1)),
        )


def compute_stats(
    data: np.ndarray | Sequence[np.ndarray],
    valid: np.ndarray | None = None,
    quantiles: tuple[float, float] = (0.01, 0.99),
) -> NormStats:
    """q01/q99 per dimension of ``data`` (N, D) — or a list of per-episode (T_i, D) arrays.

    ``valid`` is (D,) (a DoF mask) or (N, D) (per-value validity, e.g. padding); invalid values
    are ignored, and a dimension with no valid value is marked invalid.
    """
    if isinstance(data, (list, tuple)):
        x = np.concatenate([np.asarray(a, dtype=np.float64) for a in data])  # (N, D)
    else:
        x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise PolicyError(f"stats need a non-empty (N, D) array, got shape {x.shape}")
    mask = np.ones_like(x, dtype=bool) if valid is None else np.broadcast_to(np.asarray(valid, dtype=bool), x.shape)
    if not np.isfinite(x[mask]).all():
        raise PolicyError("stats input has NaN or infinite values in valid dimensions")
    bounds = [_column_bounds(x[mask[:, d], d], quantiles) for d in range(x.shape[1])]
    return NormStats(
        tuple(b[0] for b in bounds), tuple(b[1] for b in bounds), tuple(b[2] for b in bounds), int(x.shape[0])
    )


def compute_row_stats(
    chunks: Sequence[np.ndarray], valid: Sequence[np.ndarray], quantiles: tuple[float, float] = (0.01, 0.99)
) -> NormStats:
    """q01/q99 per chunk row and dimension of (H_i, D) chunks with (H_i, D) validity.

    Chunks may differ in length (sources at other rates); the statistics have the longest one's rows.
    A dimension valid somewhere but never in some row (e.g. only padding there) takes its pooled
    quantiles in that row.
    """
    if not chunks or len(chunks) != len(valid):
        raise PolicyError(f"row stats need as many validity masks as chunks, got {len(chunks)} and {len(valid)}")
    dim = chunks[0].shape[-1]
    rows = max(c.shape[0] for c in chunks)
    x = np.zeros((len(chunks), rows, dim))  # (N, H, D)
    ok = np.zeros((len(chunks), rows, dim), dtype=bool)
    for i, (c, v) in enumerate(zip(chunks, valid, strict=True)):
        x[i, : len(c)] = c
        ok[i, : len(c)] = np.broadcast_to(v, c.shape)
    pooled = compute_stats(x.reshape(-1, dim), ok.reshape(-1, dim), quantiles)
    with warnings.catch_warnings():  # a row and dimension with no valid value is NaN, then pooled
        warnings.simplefilter("ignore", RuntimeWarning)
        q = np.nanquantile(np.where(ok, x, np.nan), quantiles, axis=0)  # (2, H, D)
    lo = np.where(np.isnan(q[0]), np.array(pooled.q01), q[0])
    hi = np.where(np.isnan(q[1]), np.array(pooled.q99), q[1])
    return NormStats(
        tuple(float(v) for v in lo.ravel()), tuple(float(v) for v in hi.ravel()), pooled.valid, len(chunks), rows
    )


def _column_bounds(column: np.ndarray, quantiles: tuple[float, float]) -> tuple[float, float, bool]:
    """(q_lo, q_hi, valid) of one dimension's valid values (n_d,); no values -> an unused DoF."""
    if column.size == 0:
        return 0.0, 0.0, False
    q_lo, q_hi = np.quantile(column, quantiles)
    return float(q_lo), float(q_hi), True


def _as_float_tensor(x: Array) -> torch.Tensor:
    """A float view of the input: numpy goes through torch (sharing memory) so one code path serves both."""
    if isinstance(x, torch.Tensor):
        return x if x.is_floating_point() else x.float()
    a = np.ascontiguousarray(x)
    return torch.from_numpy(a if np.issubdtype(a.dtype, np.floating) else a.astype(np.float64))


def _like(t: torch.Tensor, original: Array) -> Array:
    return t if isinstance(original, torch.Tensor) else t.numpy()


def _bounds(stats: NormStats, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(low, half-range, valid, degenerate) per dimension — (D,), or (H, D) for an H-row chunk and
    per-row stats — on ``t``'s dtype and device."""
    if t.ndim == 0 or t.shape[-1] != stats.dim:
        raise PolicyError(f"array's last dimension is {tuple(t.shape)[-1:]}; the stats have {stats.dim}")
    q01, q99 = stats.bounds()  # (R, D)
    if stats.rows == 1:
        q01, q99 = q01[0], q99[0]
    elif t.ndim < 2:
        raise PolicyError(f"per-row stats ({stats.rows} rows) need (..., H, {stats.dim}) chunks, got {tuple(t.shape)}")
    else:  # rows past the statistics' last (a longer model horizon) take the last row's bounds
        at = np.minimum(np.arange(t.shape[-2]), stats.rows - 1)
        q01, q99 = q01[at], q99[at]
    lo = torch.tensor(q01, dtype=torch.float64)
    hi = torch.tensor(q99, dtype=torch.float64)
    degenerate = (hi - lo) < DEGENERATE
    half = torch.where(degenerate, 1.0, (hi - lo) / 2.0)
    valid = torch.tensor(stats.valid)
    return (
        lo.to(t.device, t.dtype),
        half.to(t.device, t.dtype),
        valid.to(t.device),
        degenerate.to(t.device),
    )


def normalize(x: Array, stats: NormStats, clip: float | None = 1.0) -> Array:
    """Map [q01, q99] to [-1, 1] per dimension (numpy or torch in, same kind out; any leading shape),
    then clamp to [-clip, clip] (``None``: unclamped)."""
    if isinstance(clip, bool):  # clip=False used to mean unclamped; as a bound it would clamp to 0
        raise PolicyError(f"normalize's clip is a bound or None, not {clip!r}")
    t = _as_float_tensor(x)
    lo, half, valid, degenerate = _bounds(stats, t)
    y = (t - lo) / half - 1.0
    if clip is not None:
        y = y.clamp(-float(clip), float(clip))
    return _like(torch.where(valid & ~degenerate, y, 0.0), x)


def unnormalize(y: Array, stats: NormStats) -> Array:
    """Inverse of ``normalize``: masked dimensions come back as 0, constant ones as their value."""
    t = _as_float_tensor(y)
    lo, half, valid, degenerate = _bounds(stats, t)
    x = torch.where(degenerate, lo, (t + 1.0) * half + lo)
    return _like(torch.where(valid, x, 0.0), y)


def unnormalize_chunk(normed: torch.Tensor | np.ndarray, stats: NormStats) -> np.ndarray:
    """A normalised (H, A) model chunk -> (H, 26) float32 chunk-relative targets in robot units."""
    return np.asarray(unnormalize(torch.as_tensor(normed).float().cpu(), stats).numpy(), dtype=np.float32)


def save_stats(stats: Mapping[str, NormStats], path: Path) -> None:
    """Write ``{feature: NormStats}`` (e.g. ``"action"``, ``"observation.state"``) as JSON."""
    payload = {"format": FORMAT, "features": {name: s.to_dict() for name, s in stats.items()}}
    Path(path).write_text(json.dumps(payload, indent=1))


def load_stats(path: Path) -> dict[str, NormStats]:
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"normalisation stats file {path} does not exist")
    try:
        payload = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise PolicyError(f"{path} is not a normalisation stats file (expected format {FORMAT!r})")
    if not isinstance(payload.get("features"), dict):
        raise PolicyError(f"{path} has no 'features' mapping")
    return {name: NormStats.from_dict(d, name) for name, d in payload["features"].items()}
