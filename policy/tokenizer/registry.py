"""Named action tokenizers: build one from a config, or load a saved one by its recorded kind."""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from typing import Any

from policy.errors import PolicyError
from policy.tokenizer.base import ActionTokenizer, read_meta
from policy.tokenizer.fast import FASTTokenizer
from policy.tokenizer.vision_aligned import RVQActionTokenizer

# "rvq" builds an untrained tokenizer (train it with train_rvq); "fast" fits one on data
# (pass actions=..., dof_mask=...), since FAST's vocabulary is the data's BPE.
BUILDERS: dict[str, Callable[..., ActionTokenizer]] = {
    RVQActionTokenizer.kind: RVQActionTokenizer.from_config,
    FASTTokenizer.kind: FASTTokenizer.fit,
}
LOADERS: dict[str, Callable[[str | os.PathLike[str]], ActionTokenizer]] = {
    RVQActionTokenizer.kind: RVQActionTokenizer.load,
    FASTTokenizer.kind: FASTTokenizer.load,
}


def make_action_tokenizer(name: str, **cfg: Any) -> ActionTokenizer:
    if name not in BUILDERS:
        raise PolicyError(f"unknown action tokenizer {name!r}; valid names: {sorted(BUILDERS)}")
    builder = BUILDERS[name]
    signature = inspect.signature(builder)
    try:
        signature.bind(**cfg)
    except TypeError as err:
        raise PolicyError(
            f"bad arguments for action tokenizer {name!r}: {err}; accepted: {list(signature.parameters)}"
        ) from err
    return builder(**cfg)


def load_action_tokenizer(directory: str | os.PathLike[str]) -> ActionTokenizer:
    kind = read_meta(directory)["kind"]
    if kind not in LOADERS:
        raise PolicyError(
            f"{str(directory)!r} holds an unknown tokenizer kind {kind!r}; valid kinds: {sorted(LOADERS)}"
        )
    return LOADERS[kind](directory)
