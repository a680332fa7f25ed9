"""Any LeRobot policy behind the :class:`policy.inference.Policy` contract, for baselines in the same eval path.

A baseline checkpoint (``policy.train.baseline``) is a LeRobot ``save_pretrained`` folder plus the
Wall Studio normalisation statistics and data contract: the LeRobot policy predicts a normalised
chunk of the same chunk-relative 26-D targets Wall-OSS predicts, from the normalised state and the
cameras in the training order, so ``wall-studio eval`` scores both through one path.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from policy.data.normalize import NormStats, normalize, unnormalize_chunk
from policy.data.pipeline import ACTION_STATS
from policy.errors import PolicyError
from policy.inference.checkpoint_files import CheckpointFiles, read_norm_stats

IMAGE_KEY = "observation.images.{}"
STATE_KEY = "observation.state"
# ImageNet statistics: LeRobot's vision backbones expect images normalised this way.
IMAGE_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGE_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def image_tensor(images: list[np.ndarray]) -> torch.Tensor:
    """(H, W, 3) uint8 images -> (N, 3, H, W) float, ImageNet-normalised."""
    x = (np.stack(images).astype(np.float32) / 255.0 - IMAGE_MEAN) / IMAGE_STD
    return torch.from_numpy(x).permute(0, 3, 1, 2).contiguous()


def policy_class(policy_type: str):
    """LeRobot's policy class registered under ``policy_type`` (``act``, ``diffusion``, ...)."""
    from lerobot.policies.factory import get_policy_class

    try:
        return get_policy_class(policy_type)
    except (NotImplementedError, ValueError, ImportError) as exc:
        raise PolicyError(f"LeRobot has no usable policy type {policy_type!r}: {exc}") from None


class LeRobotPolicy:
    """``infer(obs) -> {"actions": (H, 26)}`` around a LeRobot policy trained on Wall Studio chunks."""

    def __init__(
        self,
        policy,
        stats: Mapping[str, NormStats],
        contract: Mapping[str, Any],
        checkpoint: CheckpointFiles | None = None,
    ) -> None:
        self.policy = policy.eval()
        self.stats = dict(stats)
        self.contract = dict(contract)
        self.cameras = tuple(contract["cameras"])
        self.state_key = contract["state_stats"]
        self.action_stats = self.stats[ACTION_STATS]
        self.checkpoint = checkpoint

    @property
    def metadata(self) -> dict[str, Any]:
        return {
            "model": f"lerobot:{self.policy.config.type}",
            "action_dim": 26,
            "horizon": int(self.policy.config.chunk_size),
            "cameras": list(self.cameras),
            "contract": self.contract,
            "checkpoint": str(self.checkpoint.directory) if self.checkpoint else None,
            "step": self.checkpoint.step if self.checkpoint else None,
        }

    def batch(self, obs: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        images = obs.get("images") or {}
        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise PolicyError(f"observation lacks cameras {missing}; the policy was trained on {list(self.cameras)}")
        state = np.asarray(obs.get("state"), dtype=np.float64).reshape(-1)
        if state.shape != (self.stats[self.state_key].dim,):
            raise PolicyError(f"state must have {self.stats[self.state_key].dim} values, got {state.shape}")
        pixels = image_tensor([np.asarray(images[c]) for c in self.cameras])  # (N, 3, H, W)
        out = {IMAGE_KEY.format(c): pixels[i : i + 1] for i, c in enumerate(self.cameras)}
        out[STATE_KEY] = torch.from_numpy(normalize(state, self.stats[self.state_key]).astype(np.float32))[None]
        return out

    @torch.no_grad()
    def infer(self, obs: Mapping[str, Any], noise=None) -> dict[str, Any]:
        t0 = time.perf_counter()
        normed = self.policy.predict_action_chunk(self.batch(obs))[0]  # (H, 26)
        actions = unnormalize_chunk(normed, self.action_stats)
        mask = obs.get("dof_mask")
        if mask is not None:
            actions = np.where(np.asarray(mask, dtype=bool), actions, 0.0).astype(np.float32)
        return {"actions": actions, "timing": {"infer_ms": 1e3 * (time.perf_counter() - t0)}}

    def answer(self, images, question: str, max_new_tokens: int = 64) -> dict:
        raise PolicyError(f"a LeRobot {self.policy.config.type} policy has no text pathway")


def load_lerobot_policy(files: CheckpointFiles, device: str = "cpu") -> LeRobotPolicy:
    meta = files.meta
    cls = policy_class(meta["policy_type"])
    policy = cls.from_pretrained(str(files.model_dir))
    policy.to(device)
    if files.stats_path is None or not meta.get("data_contract"):
        raise PolicyError(f"baseline checkpoint {files.directory} lacks its norm_stats.json or data contract")
    return LeRobotPolicy(policy, read_norm_stats(files.stats_path), meta["data_contract"], files)
