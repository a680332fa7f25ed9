"""Deep copies of scripted experts, closures included, so an expert can be planned ahead on a copy.

``copy.deepcopy`` treats functions as atoms, but an expert keeps much of its state in closures
(``pick``'s grasp-point cache, ``in_turns``' turn counter): a deep copy would share that state with
the original, and planning ahead on the copy would advance the original too. :func:`clone_expert`
also copies each closure cell (shared cells stay shared, as in the original), while the sim objects
an expert only reads (``SimView``, MuJoCo models and data) and module-level names are kept as they
are: the copy acts on whatever view it is handed.
"""

from __future__ import annotations

import copy
import types
from collections import deque
from typing import Any

import numpy as np

_ATOMS = (
    type(None),
    bool,
    int,
    float,
    complex,
    str,
    bytes,
    type,
    types.ModuleType,
    types.BuiltinFunctionType,
    types.CodeType,
    range,
    type(Ellipsis),
    np.generic,
    np.dtype,
)


def _is_sim_object(x: Any) -> bool:
    mod = type(x).__module__ or ""
    return mod.startswith("mujoco") or type(x).__name__ == "SimView"


def clone_expert(expert: Any) -> Any:
    """An independent copy of ``expert`` (any object graph of segments, closures, arrays, containers)."""
    return _clone(expert, {})


def _clone(x: Any, memo: dict[int, Any]) -> Any:
    if isinstance(x, _ATOMS) or _is_sim_object(x):
        return x
    key = id(x)
    if key in memo:
        return memo[key]
    if isinstance(x, types.FunctionType):
        return _clone_function(x, memo)
    if isinstance(x, types.MethodType):
        out = types.MethodType(_clone(x.__func__, memo), _clone(x.__self__, memo))
    elif isinstance(x, np.ndarray):
        out = x.copy()
    elif isinstance(x, list):
        out = memo[key] = []
        out.extend(_clone(v, memo) for v in x)
    elif isinstance(x, deque):
        out = memo[key] = deque(maxlen=x.maxlen)
        out.extend(_clone(v, memo) for v in x)
    elif isinstance(x, dict) and type(x) is dict:
        out = memo[key] = {}
        out.update((_clone(k, memo), _clone(v, memo)) for k, v in x.items())
    elif isinstance(x, tuple) and type(x) is tuple:
        out = tuple(_clone(v, memo) for v in x)
    elif isinstance(x, (set, frozenset)):
        out = type(x)(_clone(v, memo) for v in x)
    elif hasattr(x, "__dict__") and not _slot_names(type(x)):  # ``abc.ABC`` declares empty slots: still a dict
        out = memo[key] = object.__new__(type(x))
        for k, v in vars(x).items():
            object.__setattr__(out, k, _clone(v, memo))
        return out
    else:  # anything else (named tuples, slotted classes): the standard protocol, functions inside stay shared
        out = copy.deepcopy(x, {})
    memo[key] = out
    return out


def _slot_names(cls: type) -> list[str]:
    names = []
    for c in cls.__mro__:
        slots = c.__dict__.get("__slots__", ())
        names += [slots] if isinstance(slots, str) else list(slots)
    return [n for n in names if n not in ("__dict__", "__weakref__")]


def _clone_function(fn: types.FunctionType, memo: dict[int, Any]) -> types.FunctionType:
    cells = fn.__closure__ or ()
    new_cells = []
    for cell in cells:
        if id(cell) not in memo:
            memo[id(cell)] = types.CellType()
        new_cells.append(memo[id(cell)])
    out = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, tuple(new_cells) or None)
    out.__kwdefaults__ = fn.__kwdefaults__
    memo[id(fn)] = out  # before filling the cells: a closure may refer to the function itself
    for cell, new in zip(cells, new_cells):
        try:
            value = cell.cell_contents
        except ValueError:  # an empty cell (a name assigned later in the enclosing scope)
            continue
        if not _filled(new):
            new.cell_contents = _clone(value, memo)
    return out


def _filled(cell: types.CellType) -> bool:
    try:
        cell.cell_contents
    except ValueError:
        return False
    return True
