"""The action-tokenizer protocol the VLA model codes against, plus shared input checks and file IO.

An action tokenizer maps a normalised action chunk ``(B, H, 26)`` to a fixed-width row of discrete
codes ``(B, num_tokens)`` in ``[0, vocab_size)``, padded with :data:`PAD` (-1) where a chunk needs
fewer tokens (FAST is variable-length; RVQ always fills every position). The model turns code ``c``
into vocabulary id ``action_token_offset + c``. A tokenizer folder holds ``tokenizer.json`` (whose
``"kind"`` names the registry entry that loads it) and, for learned tokenizers, safetensors weights.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from policy.errors import PolicyError

ACTION_DIM = 26
PAD = -1
META_FILE = "tokenizer.json"


@runtime_checkable
class ActionTokenizer(Protocol):
    kind: str
    vocab_size: int  # distinct codes; the model reserves this many added vocabulary entries
    num_tokens: int  # width of an encoded row (the most tokens one chunk can take)

    def encode(
        self, actions: torch.Tensor, dof_mask: torch.Tensor, state: torch.Tensor | None = None
    ) -> torch.Tensor:  # (B, num_tokens) int64, PAD where unused
        ...

    def decode(
        self,
        codes: torch.Tensor,
        state: torch.Tensor | None = None,
        horizon: int | None = None,
        dof_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:  # (B, horizon, 26)
        ...

    def save(self, directory: str | os.PathLike[str]) -> Path: ...


def as_tensor(x: Any, dtype: torch.dtype, name: str) -> torch.Tensor:
    """Accept numpy arrays or tensors; refuse anything else with a clear message."""
    if isinstance(x, torch.Tensor):
        return x.to(dtype)
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x)).to(dtype)
    raise PolicyError(f"{name} must be a torch.Tensor or numpy array, got {type(x).__name__}")


def check_chunk(actions: Any, dof_mask: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a (B, H, 26) action chunk and its (B, 26) DoF mask; return float32 / bool tensors."""
    actions = as_tensor(actions, torch.float32, "actions")
    dof_mask = as_tensor(dof_mask, torch.bool, "dof_mask")
    if actions.ndim != 3 or actions.shape[-1] != ACTION_DIM:
        raise PolicyError(f"actions must have shape (B, H, {ACTION_DIM}), got {tuple(actions.shape)}")
    if actions.shape[1] < 2:
        raise PolicyError(f"action chunks need a horizon of at least 2 frames, got H={actions.shape[1]}")
    if dof_mask.shape != (actions.shape[0], ACTION_DIM):
        raise PolicyError(
            f"dof_mask must have shape (B, {ACTION_DIM}) = {(actions.shape[0], ACTION_DIM)}, "
            f"got {tuple(dof_mask.shape)}"
        )
    if not torch.isfinite(actions).all():
        raise PolicyError("actions contain NaN or inf")
    return actions, dof_mask


def check_codes(codes: Any, num_tokens: int) -> torch.Tensor:
    """Validate a (B, T) code tensor; T may be shorter or longer than ``num_tokens`` (decoders pad/truncate)."""
    codes = as_tensor(codes, torch.int64, "codes")
    if codes.ndim != 2:
        raise PolicyError(f"codes must have shape (B, T) (num_tokens={num_tokens}), got {tuple(codes.shape)}")
    return codes


def write_meta(directory: str | os.PathLike[str], meta: dict[str, Any]) -> Path:
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    (out / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True))
    return out


def read_meta(directory: str | os.PathLike[str], kind: str | None = None) -> dict[str, Any]:
    path = Path(directory) / META_FILE
    if not path.is_file():
        raise PolicyError(f"no {META_FILE} in {str(directory)!r}: not a saved action tokenizer")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise PolicyError(f"{path} is not valid JSON: {err}") from err
    if not isinstance(meta, dict) or "kind" not in meta:
        raise PolicyError(f"{path} has no 'kind' entry")
    if kind is not None and meta["kind"] != kind:
        raise PolicyError(f"{path} holds a {meta['kind']!r} tokenizer, expected {kind!r}")
    return meta
