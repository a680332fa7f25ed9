"""A WallOSS model folder: ``config.json`` + ``model.safetensors`` (no pickle), plus the text tokenizer
the model carries, if any.

This module knows the files, not the model class: ``WallOSS.save_pretrained`` / ``from_pretrained``
(in :mod:`policy.model.wall_oss`) build the model and call these functions, so the dependency runs
one way only.
"""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_model, save_model
from torch import nn

from policy.config import WallOSSConfig
from policy.errors import PolicyError
from policy.text_tokenizer import has_tokenizer_files, load_text_tokenizer, model_text_tokenizer, save_text_tokenizer

FORMAT = "wall-oss-checkpoint/1"
CONFIG_FILE, WEIGHTS_FILE = "config.json", "model.safetensors"


def save_weights(model: nn.Module, directory: str | Path) -> Path:
    """Write a WallOSS ``model`` (its ``config`` and parameters, and its text tokenizer) into ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "config": model.config.to_dict()}
    (directory / CONFIG_FILE).write_text(json.dumps(payload, indent=2))
    save_model(model, str(directory / WEIGHTS_FILE))  # drops the tied LM-head duplicate
    tokenizer = model_text_tokenizer(model)
    if tokenizer is not None:  # e.g. a released model's own: a checkpoint keeps tokenizing as it trained
        save_text_tokenizer(tokenizer, directory)
    return directory


def read_config(directory: str | Path) -> WallOSSConfig:
    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise PolicyError(f"no {CONFIG_FILE} in {directory}: not a WallOSS checkpoint directory")
    payload = json.loads(path.read_text())
    if payload.get("format") != FORMAT:
        raise PolicyError(f"{path} has format {payload.get('format')!r}; expected {FORMAT!r}")
    return WallOSSConfig.from_dict(payload["config"])


def load_weights(model: nn.Module, directory: str | Path, device: str = "cpu") -> nn.Module:
    """Fill ``model`` (built from ``read_config(directory)``) with the folder's weights and text tokenizer."""
    weights = Path(directory) / WEIGHTS_FILE
    if not weights.is_file():
        raise PolicyError(f"no {WEIGHTS_FILE} in {directory}")
    missing, unexpected = load_model(model, str(weights), strict=False, device=str(device))
    if missing or unexpected:
        raise PolicyError(
            f"checkpoint {directory} does not match its config: missing {missing[:5]}, unexpected {unexpected[:5]}"
        )
    has_tokenizer = has_tokenizer_files(directory)
    model.text_tokenizer = load_text_tokenizer(directory, model.config.tokens) if has_tokenizer else None
    return model
