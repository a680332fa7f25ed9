"""``train_rvq``: fit a Vision-Aligned RVQ tokenizer on action chunks.

This is the Python API; the command line (``python -m policy.tokenizer``) is :mod:`policy.tokenizer.cli`.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tqdm.auto import tqdm

from policy.errors import PolicyError
from policy.tokenizer.base import ACTION_DIM, as_tensor, check_chunk
from policy.tokenizer.vision_aligned import RVQActionTokenizer, RVQConfig, make_config


def _optional(x: Any, name: str, n: int) -> torch.Tensor | None:
    if x is None:
        return None
    t = as_tensor(x, torch.float32, name)
    if t.ndim != 2 or t.shape[0] != n:
        raise PolicyError(f"{name} must have shape (N, D) with N={n} chunks, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise PolicyError(f"{name} contains NaN or inf")
    return t


def _stats(x: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor] | None:
    if x is None:
        return None
    return x.mean(0), x.std(0, unbiased=False).clamp_min(1e-6)


def _config_for_data(config: RVQConfig | None, preset: str, horizon: int, dims: dict[str, int]) -> RVQConfig:
    if config is None:
        return make_config(preset, horizon=horizon, **dims)
    wrong = {k: (getattr(config, k), v) for k, v in dims.items() if getattr(config, k) != v}
    if wrong:
        raise PolicyError(f"config does not match the data (config, data): {wrong}")
    return config


def _lr_at(step: int, steps: int, lr: float, warmup: int) -> float:
    if step < warmup:
        return lr * (step + 1) / warmup
    progress = (step - warmup) / max(steps - warmup, 1)
    return lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * progress)))


def train_rvq(
    chunks: Any,
    states: Any = None,
    visual_feats: Any = None,
    steps: int = 2000,
    *,
    dof_mask: Any = None,
    next_obs: Any = None,
    config: RVQConfig | None = None,
    preset: str = "base",
    batch_size: int = 64,
    lr: float = 2e-3,
    weight_decay: float = 1e-4,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    tokenizer: RVQActionTokenizer | None = None,
) -> tuple[RVQActionTokenizer, list[dict[str, float]]]:
    """Train a Vision-Aligned RVQ tokenizer on (N, H, 26) chunks; return it (eval mode) and per-step losses.

    Alignment and next-frame losses are used when ``visual_feats`` / ``next_obs`` are given. Pass
    ``tokenizer`` to continue training an existing one. The config's data sizes (horizon,
    state/visual/next dims) are taken from the arrays unless ``config`` is given.
    """
    actions = as_tensor(chunks, torch.float32, "chunks")
    all_active = torch.ones(actions.shape[0] if actions.ndim else 0, ACTION_DIM, dtype=torch.bool)
    actions, mask = check_chunk(actions, all_active if dof_mask is None else dof_mask)
    n = actions.shape[0]
    state, visual, nxt = (
        _optional(states, "states", n),
        _optional(visual_feats, "visual_feats", n),
        _optional(next_obs, "next_obs", n),
    )
    if steps < 1 or batch_size < 1:
        raise PolicyError(f"steps and batch_size must be >= 1, got steps={steps}, batch_size={batch_size}")
    torch.manual_seed(seed)
    dims = {
        "state_dim": 0 if state is None else state.shape[1],
        "visual_dim": 0 if visual is None else visual.shape[1],
        "next_obs_dim": 0 if nxt is None else nxt.shape[1],
    }
    if tokenizer is None:
        tokenizer = RVQActionTokenizer(_config_for_data(config, preset, actions.shape[1], dims))
        for (mean_buf, std_buf), stats in (
            ((tokenizer.state_mean, tokenizer.state_std), _stats(state)),
            ((tokenizer.next_mean, tokenizer.next_std), _stats(nxt)),
        ):
            if stats is not None:
                mean_buf.copy_(stats[0])
                std_buf.copy_(stats[1])
    else:
        _config_for_data(tokenizer.config, preset, actions.shape[1], dims)
    tokenizer.to(device).train()
    cfg = tokenizer.config
    opt = torch.optim.AdamW(tokenizer.parameters(), lr=lr, weight_decay=weight_decay)
    gen = torch.Generator().manual_seed(seed)
    history: list[dict[str, float]] = []
    bar = tqdm(range(steps), desc="rvq tokenizer", disable=not progress, leave=False)
    for step in bar:
        idx = torch.randint(n, (min(batch_size, n),), generator=gen)
        # Quantiser dropout: some steps decode from a random prefix of the levels, so every depth
        # decodes sensibly on its own (coarse first, corrections later).
        num_levels = None
        if cfg.quantizer_dropout > 0 and torch.rand((), generator=gen).item() < cfg.quantizer_dropout:
            num_levels = int(torch.randint(1, cfg.num_levels + 1, (), generator=gen))
        batch = [None if t is None else t[idx].to(device) for t in (actions, mask, state, visual, nxt)]
        terms = tokenizer.losses(*batch, num_levels=num_levels)
        for group in opt.param_groups:
            group["lr"] = _lr_at(step, steps, lr, warmup=min(100, steps // 10 + 1))
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(tokenizer.parameters(), 1.0)
        opt.step()
        record = {k: float(v.detach()) for k, v in terms.items()}
        history.append(record)
        if progress and step % 10 == 0:
            bar.set_postfix(recon=f"{record['recon']:.4f}", perplexity=f"{record['perplexity']:.1f}")
    bar.close()
    return tokenizer.eval(), history
