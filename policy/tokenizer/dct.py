"""Orthonormal DCT-II / DCT-III over the time axis, as a cached matrix product.

Action chunks are short (tens of frames), so an ``(H, H)`` matrix product is as fast as an FFT
and works the same in numpy (FAST) and torch (the RVQ tokenizer's DCT-domain loss, with gradients).
The orthonormal scaling makes DCT-III the exact inverse (transpose) of DCT-II and preserves energy,
which is what bounds FAST's round-trip error by its quantisation step.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from policy.errors import PolicyError


@lru_cache(maxsize=64)
def _dct_matrix_cached(n: int) -> np.ndarray:
    k = np.arange(n)[:, None]  # (n, 1) frequency
    t = np.arange(n)[None, :]  # (1, n) time
    mat = np.sqrt(2.0 / n) * np.cos(np.pi * (2 * t + 1) * k / (2 * n))  # (n, n)
    mat[0] /= np.sqrt(2.0)
    mat.setflags(write=False)
    return mat


def dct_matrix(n: int) -> np.ndarray:
    """Orthonormal DCT-II matrix ``C`` (n, n): ``coeffs = C @ signal``, ``signal = C.T @ coeffs``."""
    if n < 1:
        raise PolicyError(f"DCT length must be >= 1, got {n}")
    return _dct_matrix_cached(int(n))


def dct(x: np.ndarray, axis: int = -2) -> np.ndarray:
    """DCT-II (orthonormal) of a numpy array along ``axis`` (default: time of a (..., H, D) chunk)."""
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)
    return np.moveaxis(x @ dct_matrix(x.shape[-1]).T, -1, axis)


def idct(x: np.ndarray, axis: int = -2) -> np.ndarray:
    """DCT-III (orthonormal), the inverse of :func:`dct`."""
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)
    return np.moveaxis(x @ dct_matrix(x.shape[-1]), -1, axis)


def torch_dct(x: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Differentiable DCT-II (orthonormal) of a tensor along ``dim``."""
    x = x.movedim(dim, -1)
    mat = torch.from_numpy(dct_matrix(x.shape[-1]).copy()).to(dtype=x.dtype, device=x.device)  # (n, n)
    return (x @ mat.T).movedim(-1, dim)


def torch_idct(x: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Differentiable DCT-III (orthonormal), the inverse of :func:`torch_dct`."""
    x = x.movedim(dim, -1)
    mat = torch.from_numpy(dct_matrix(x.shape[-1]).copy()).to(dtype=x.dtype, device=x.device)  # (n, n)
    return (x @ mat).movedim(-1, dim)
