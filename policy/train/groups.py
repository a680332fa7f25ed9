"""Parameter lists or group dicts, normalised to torch's param-group form and checked."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch

from policy.errors import PolicyError

ParamsLike = Iterable[torch.Tensor] | Iterable[Mapping[str, Any]]


def as_param_groups(params: ParamsLike, name: str) -> list[dict[str, Any]]:
    """``[{"params": [...], **overrides}, ...]`` from tensors or group dicts (not both)."""
    items = list(params)
    if all(isinstance(item, torch.Tensor) for item in items):
        groups = [{"params": items}]
    elif all(isinstance(item, Mapping) for item in items):
        groups = [dict(item) for item in items]
        for group in groups:
            if "params" not in group:
                raise PolicyError(f"{name}: every param group needs a 'params' key, got keys {sorted(group)}")
            group["params"] = list(group["params"])
    else:
        raise PolicyError(f"{name}: give either tensors or param-group dicts, not a mix")
    return groups


def flat_params(groups: list[dict[str, Any]]) -> list[torch.Tensor]:
    return [p for group in groups for p in group["params"]]


def check_disjoint(*named: tuple[str, list[torch.Tensor]]) -> None:
    """Each parameter appears once in all lists together (a param in two optimizers steps twice)."""
    seen: dict[int, str] = {}
    for name, params in named:
        for p in params:
            if id(p) in seen:
                raise PolicyError(f"a parameter of shape {tuple(p.shape)} is in {seen[id(p)]} and in {name}")
            seen[id(p)] = name


def check_matrices(params: list[torch.Tensor], name: str) -> None:
    for p in params:
        if p.ndim != 2:
            raise PolicyError(
                f"{name} takes only 2-D matrices; got shape {tuple(p.shape)} "
                "(put biases, norms, embeddings and 1-D/conv weights in the AdamW list)"
            )
