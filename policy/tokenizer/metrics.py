"""Reconstruction metrics shared by the training entry point, tests and the benchmark."""

from __future__ import annotations

from typing import Any

import torch

from policy.tokenizer.base import ActionTokenizer, as_tensor, check_chunk
from policy.tokenizer.vision_aligned import RVQActionTokenizer


def _masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> tuple[float, float]:
    m = mask[:, None, :].to(pred.dtype).expand_as(pred)
    return float(((pred - target).pow(2) * m).sum()), float(m.sum())


def _batches(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def reconstruction_error(
    tokenizer: ActionTokenizer, actions: Any, mask: Any, state: Any = None, batch_size: int = 256
) -> float:
    """Mean squared error over active DoFs after an encode/decode round trip."""
    actions, mask = check_chunk(actions, mask)
    state = None if state is None else as_tensor(state, torch.float32, "state")
    err = count = 0.0
    for s in _batches(actions.shape[0], batch_size):
        st = None if state is None else state[s]
        codes = tokenizer.encode(actions[s], mask[s], st)
        e, c = _masked_mse(tokenizer.decode(codes, st, horizon=actions.shape[1]), actions[s], mask[s])
        err, count = err + e, count + c
    return err / max(count, 1.0)


def reconstruction_error_by_depth(
    tokenizer: RVQActionTokenizer, actions: Any, mask: Any, state: Any = None, batch_size: int = 256
) -> list[float]:
    """Masked MSE decoding only the first ``d`` RVQ levels, for d = 1..num_levels."""
    actions, mask = check_chunk(actions, mask)
    state = None if state is None else as_tensor(state, torch.float32, "state")
    levels = tokenizer.config.num_levels
    err, count = [0.0] * levels, 0.0
    for s in _batches(actions.shape[0], batch_size):
        st = None if state is None else state[s]
        codes = tokenizer.encode(actions[s], mask[s], st)
        for d in range(levels):
            recon = tokenizer.decode(codes, st, horizon=actions.shape[1], depth=d + 1)
            e, c = _masked_mse(recon, actions[s], mask[s])
            err[d] += e
        count += c
    return [e / max(count, 1.0) for e in err]
