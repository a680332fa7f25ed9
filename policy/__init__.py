"""policy: the Wall-OSS-0.5 model, its sequence builder and training helpers.

The public names below are imported lazily (PEP 562): ``from policy import WallOSS`` loads the model
stack on first use, while ``import policy.serving.client`` (what a robot-side process needs) loads
neither torch nor the model.
"""

from __future__ import annotations

import importlib
from typing import Any

from policy.errors import PolicyError

# public name -> the module that defines it
_LAZY = {
    "IGNORE_INDEX": "policy.batch",
    "Batch": "policy.batch",
    "TokenType": "policy.batch",
    "ActionExpertConfig": "policy.config",
    "FlowConfig": "policy.config",
    "LossConfig": "policy.config",
    "SequenceConfig": "policy.config",
    "TextConfig": "policy.config",
    "VisionConfig": "policy.config",
    "WallOSSConfig": "policy.config",
    "InferenceConfig": "policy.inference",
    "Policy": "policy.inference",
    "load_policy": "policy.inference",
    "LoadReport": "policy.model",
    "WallOSS": "policy.model",
    "optimizer_params": "policy.params",
    "param_counts": "policy.params",
    "param_groups": "policy.params",
    "Sample": "policy.sequence",
    "SequenceBuilder": "policy.sequence",
    "load_text_tokenizer": "policy.text_tokenizer",
    "ActionTokenizer": "policy.tokenizer",
    "FASTTokenizer": "policy.tokenizer",
    "RVQActionTokenizer": "policy.tokenizer",
    "RVQConfig": "policy.tokenizer",
    "load_action_tokenizer": "policy.tokenizer",
    "make_action_tokenizer": "policy.tokenizer",
    "reconstruction_error_by_depth": "policy.tokenizer",
    "train_rvq": "policy.tokenizer",
}
# subpackages reachable as ``policy.<name>`` after a bare ``import policy``, as before the lazy imports
_SUBPACKAGES = ("data", "inference", "model", "serving", "tokenizer", "train")


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip this hook
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f"policy.{name}")
    raise AttributeError(f"module 'policy' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY, *_SUBPACKAGES})


__all__ = ["PolicyError", *_LAZY]
