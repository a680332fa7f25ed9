"""msgpack with numpy arrays as an extension type (openpi's wire format idea, our own codec).

An array travels as ext type 1 holding ``msgpack([dtype.str, shape, raw bytes])``; numpy scalars
become Python numbers. Only plain numeric / bool dtypes decode: an object array could not be
rebuilt without pickle, which is never used.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from policy.errors import PolicyError

NDARRAY_EXT = 1
_KINDS = "biufc"  # bool, int, uint, float, complex


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _KINDS:
            raise PolicyError(f"cannot send an array of dtype {obj.dtype}; only numeric and bool arrays")
        a = np.ascontiguousarray(obj)
        return msgpack.ExtType(NDARRAY_EXT, msgpack.packb([a.dtype.str, list(a.shape), a.tobytes()]))
    if isinstance(obj, np.generic):
        return obj.item()
    raise PolicyError(f"cannot encode a {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != NDARRAY_EXT:
        raise PolicyError(f"unknown msgpack extension type {code}")
    dtype, shape, raw = msgpack.unpackb(data)
    dt = np.dtype(dtype)
    if dt.kind not in _KINDS:
        raise PolicyError(f"refusing an array of dtype {dt}")
    count = int(np.prod(shape)) if shape else 1
    if count * dt.itemsize != len(raw):
        raise PolicyError(f"array payload has {len(raw)} bytes; shape {shape} of {dt} needs {count * dt.itemsize}")
    return np.frombuffer(raw, dtype=dt).reshape(shape).copy()


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpackb(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, ext_hook=_ext_hook, raw=False, strict_map_key=False)
    except PolicyError:
        raise
    except Exception as exc:  # noqa: BLE001 - any malformed payload is one clear error
        raise PolicyError(f"malformed msgpack message: {type(exc).__name__}: {exc}") from exc
