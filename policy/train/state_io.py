"""Optimizer/scheduler state dicts to safetensors + JSON and back (no pickle, no torch.load).

A nested state (dicts, lists, tuples, numbers, strings, None, tensors) is split into a flat
``{name: tensor}`` map for ``safetensors`` and a JSON-able skeleton in which each tensor is
replaced by ``{"__tensor__": name}``. Tuples are kept as ``{"__tuple__": [...]}`` and int dict
keys (torch numbers optimizer state by int) as ``{"__intkeys__": {...}}`` so loading gives back
exactly what ``load_state_dict`` expects. A sharded (FSDP) tensor is stored as this rank's shard;
:func:`reshard_optimizer_state_` wraps it like its parameter again after loading.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch.distributed.tensor import DTensor

from policy.errors import PolicyError


def split_state(state: Any) -> tuple[dict[str, torch.Tensor], Any]:
    tensors: dict[str, torch.Tensor] = {}

    def walk(node: Any, path: str) -> Any:
        if isinstance(node, DTensor):
            node = node.to_local()  # each rank saves its own file: its shard is its state
        if isinstance(node, torch.Tensor):
            tensors[path] = node.detach().contiguous().cpu()
            return {"__tensor__": path}
        if isinstance(node, dict):
            if node and all(isinstance(k, int) for k in node):
                return {"__intkeys__": {str(k): walk(v, f"{path}.{k}") for k, v in node.items()}}
            for k in node:
                if not isinstance(k, str):
                    raise PolicyError(f"state key {k!r} at {path or '<root>'} is neither str nor int")
            return {k: walk(v, f"{path}.{k}" if path else k) for k, v in node.items()}
        if isinstance(node, tuple):
            return {"__tuple__": [walk(v, f"{path}.{i}") for i, v in enumerate(node)]}
        if isinstance(node, list):
            return [walk(v, f"{path}.{i}") for i, v in enumerate(node)]
        if node is None or isinstance(node, (bool, int, float, str)):
            return node
        raise PolicyError(f"cannot store a {type(node).__name__} at {path or '<root>'} in a checkpoint")

    return tensors, walk(state, "")


def join_state(tensors: dict[str, torch.Tensor], skeleton: Any) -> Any:
    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            if set(node) == {"__tensor__"}:
                name = node["__tensor__"]
                if name not in tensors:
                    raise PolicyError(f"checkpoint skeleton names tensor {name!r} that the safetensors file lacks")
                return tensors[name]
            if set(node) == {"__tuple__"}:
                return tuple(walk(v) for v in node["__tuple__"])
            if set(node) == {"__intkeys__"}:
                return {int(k): walk(v) for k, v in node["__intkeys__"].items()}
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(skeleton)


def reshard_optimizer_state_(optimizer: torch.optim.Optimizer) -> None:
    """After ``load_state_dict``: the state of a sharded parameter was saved as this rank's shard, and
    torch loads it as a plain tensor; wrap it in the parameter's layout again (scalars such as
    ``step`` stay plain, as the optimizer made them)."""
    for group in optimizer.param_groups:
        for param in group["params"]:
            if not isinstance(param, DTensor):
                continue
            state = optimizer.state.get(param, {})
            local = param.to_local()
            for key, value in state.items():
                if isinstance(value, torch.Tensor) and not isinstance(value, DTensor) and value.dim() > 0:
                    if value.shape != local.shape:
                        raise PolicyError(
                            f"optimizer state {key!r} has shape {tuple(value.shape)}; this rank's shard of its "
                            f"parameter is {tuple(local.shape)} (resume with the world size that saved it)"
                        )
                    state[key] = DTensor.from_local(
                        value,
                        param.device_mesh,
                        param.placements,
                        run_check=False,
                        shape=param.shape,
                        stride=param.stride(),
                    )


def save_state(state: Any, stem: Path) -> tuple[Path, Path]:
    """Write ``<stem>.safetensors`` and ``<stem>.json``; returns both paths."""
    tensors, skeleton = split_state(state)
    stem = Path(stem)
    st_path, json_path = stem.with_suffix(".safetensors"), stem.with_suffix(".json")
    save_file(tensors, str(st_path))
    json_path.write_text(json.dumps(skeleton))
    return st_path, json_path


def load_state(stem: Path, device: torch.device | str = "cpu") -> Any:
    stem = Path(stem)
    st_path, json_path = stem.with_suffix(".safetensors"), stem.with_suffix(".json")
    for path in (st_path, json_path):
        if not path.is_file():
            raise PolicyError(f"optimizer checkpoint file {path} does not exist")
    try:
        skeleton = json.loads(json_path.read_text())
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{json_path} is not valid JSON: {exc}") from exc
    return join_state(load_file(str(st_path), device=str(device)), skeleton)
