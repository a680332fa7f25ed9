"""A debug-preset checkpoint in the trainer's run-dir layout, with synthetic normalisation stats."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from policy.config import WallOSSConfig
from policy.data.normalize import NormStats, save_stats
from policy.model import WallOSS
from sim import action_space as A
from sim.env import STATE_NAMES

SOURCE = "aloha_demo"


def synthetic_stats(mask: np.ndarray) -> dict[str, NormStats]:
    """Chunk-relative action ranges a few cm / degrees wide around 'hold still', and broad state ranges."""
    lo, hi = np.zeros(A.ACTION_DIM), np.zeros(A.ACTION_DIM)
    for arm in A.ARMS:
        pos, rot, grip = A.ARM_SLICES[arm]
        lo[pos], hi[pos] = -0.02, 0.02
        lo[rot], hi[rot] = A.IDENTITY_ROT6D - 0.05, A.IDENTITY_ROT6D + 0.05
        lo[grip], hi[grip] = 0.4, 0.6  # narrow: an untrained model's chunks stay in range
    lo[A.BASE_VEL], hi[A.BASE_VEL] = -0.1, 0.1
    lo[A.LIFT], hi[A.LIFT] = 0.0, 0.1
    lo[A.HEAD], hi[A.HEAD] = -0.2, 0.2
    action = NormStats(tuple(lo), tuple(hi), tuple(bool(m) for m in mask), 1000)
    n = len(STATE_NAMES)
    state = NormStats(tuple([-2.0] * n), tuple([2.0] * n), tuple([True] * n), 1000)
    return {"action": action, f"observation.state/{SOURCE}": state}


def write_debug_run(
    run_dir: Path,
    mask: np.ndarray,
    step: int = 5,
    seed: int = 0,
    cameras: tuple[str, ...] | None = None,
    nan_output: bool = False,
) -> Path:
    """RUN_DIR/latest -> checkpoints/step_N/{model/, norm_stats.json, trainer.json}; returns the run dir.

    ``nan_output`` stores a NaN velocity-head bias, so the real model predicts NaN chunks.
    """
    torch.manual_seed(seed)
    model = WallOSS(WallOSSConfig.preset("debug"))
    if nan_output:
        with torch.no_grad():
            model.action_head.action_proj_back.weight.fill_(float("nan"))
    ckpt = run_dir / "checkpoints" / f"step_{step:06d}"
    model.save_pretrained(ckpt / "model")
    save_stats(synthetic_stats(mask), ckpt / "norm_stats.json")
    train_config = {"preset": "debug", "cameras": list(cameras) if cameras else None}
    (ckpt / "trainer.json").write_text(
        json.dumps(
            {
                "format": "wall-oss-train-checkpoint/1",
                "step": step,
                "world_size": 1,
                "train_config": train_config,
                "model": "model",
                "norm_stats": "norm_stats.json",
                "tokenizer": None,
            }
        )
    )
    (run_dir / "latest").write_text(f"checkpoints/{ckpt.name}\n")
    return run_dir
