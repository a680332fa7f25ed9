"""Shared builders for the model tests: the debug preset, a fixed two-sample batch."""

from __future__ import annotations

import numpy as np
import torch

from policy.batch import Batch
from policy.config import WallOSSConfig
from policy.sequence import SequenceBuilder


def debug_config(**changes) -> WallOSSConfig:
    return WallOSSConfig.preset("debug").replace(**changes)


def image(rng: np.random.Generator, h: int = 48, w: int = 64) -> np.ndarray:
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def make_batch(builder: SequenceBuilder, seed: int = 0, codes=(1, 2, 3, -1)) -> Batch:
    """An action sample with two cameras + discrete codes, and a grounding sample (no actions)."""
    rng = np.random.default_rng(seed)
    cfg = builder.config
    horizon, dim = cfg.action.horizon, cfg.action.action_dim
    dof = np.ones(dim, dtype=bool)
    dof[20:] = False  # a bimanual robot without base, lift and head
    action = builder.action_sample(
        {"front": image(rng), "wrist": image(rng)},
        "pick up the red cube",
        state=rng.uniform(-1, 1, 14),
        actions=rng.normal(size=(horizon - 4, dim)).clip(-1, 1),
        dof_mask=dof,
        action_codes=np.asarray(codes),
        rng=rng,
    )
    grounding = builder.multimodal_sample({"front": image(rng)}, "Point to the cube.", "<point>[12,30]</point>")
    return builder.collate([action, grounding])


def fixed_noise(batch: Batch, cfg: WallOSSConfig, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(batch.batch_size, cfg.action.horizon, cfg.action.action_dim, generator=g)
    tau = torch.rand(batch.batch_size, generator=g) * 0.999
    return noise, tau
