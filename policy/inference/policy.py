"""Policy: observation -> 26-D action chunk, with the same transforms training used.

An observation is ``{"images": {camera: (H, W, 3) uint8}, "state": (S,) float, "instruction": str}``
(optionally ``"dof_mask": (26,) bool``). The state is normalised with the checkpoint's statistics,
the sample is built by :class:`policy.SequenceBuilder` exactly as the data pipeline builds it, the
model samples a normalised chunk (prefix KV cache computed once, reused by every denoising step)
and the chunk is unnormalised with the ``action`` statistics. The result is chunk-relative: row k
is the target of tick ``t + k`` relative to the EE pose at the observation tick ``t``
(:mod:`policy.data.chunks`).

Optimisations are chosen by ``InferenceConfig``: ``"auto"`` turns CUDA graphs and fused kernels on
when the model is on CUDA and leaves the plain eager path on CPU.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policy.data.normalize import NormStats, normalize, unnormalize_chunk
from policy.data.pipeline import ACTION_STATS  # the key of the chunk-relative action statistics
from policy.errors import PolicyError
from policy.inference.checkpoint_files import CheckpointFiles, read_norm_stats, resolve_checkpoint
from policy.inference.cuda_graph import GraphedSampler, cuda_graphs_available
from policy.inference.fused import fuse_model, fused_available
from policy.inference.lerobot_adapter import load_lerobot_policy
from policy.model import WallOSS
from policy.sequence import SequenceBuilder

STATE_PREFIX = "observation.state"
SWITCHES = ("auto", "on", "off")


@dataclass(frozen=True)
class InferenceConfig:
    device: str = "auto"  # "auto" = cuda when available, else cpu
    dtype: str = "auto"  # "auto" = bfloat16 on cuda, float32 on cpu
    num_steps: int | None = None  # None = the model's flow.num_steps (10)
    use_cache: bool = True  # prefix KV cache reused by every denoising step
    cuda_graph: str = "auto"
    fused: str = "auto"
    source: str | None = None  # which source's state statistics, when the checkpoint has several

    def __post_init__(self) -> None:
        for name in ("cuda_graph", "fused"):
            if getattr(self, name) not in SWITCHES:
                raise PolicyError(f"{name} must be one of {SWITCHES}, got {getattr(self, name)!r}")
        if self.dtype not in ("auto", "float32", "bfloat16", "float16"):
            raise PolicyError(f"dtype must be auto, float32, bfloat16 or float16; got {self.dtype!r}")
        if self.num_steps is not None and self.num_steps < 1:
            raise PolicyError(f"num_steps must be >= 1, got {self.num_steps}")


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise PolicyError(f"device {name!r} requested but CUDA is not available; use 'cpu' or 'auto'")
    return torch.device(name)


def _dtype(name: str, device: torch.device) -> torch.dtype:
    if name == "auto":
        return torch.bfloat16 if device.type == "cuda" else torch.float32
    return getattr(torch, name)


def _switch(value: str, available: bool, what: str) -> bool:
    if value == "on" and not available:
        raise PolicyError(f"{what} requested (on) but unavailable here (needs CUDA); use 'auto' or 'off'")
    return value == "on" or (value == "auto" and available)


def state_key(stats: Mapping[str, NormStats], source: str | None) -> str | None:
    """The proprioception statistics to use: the one present, or the named source's."""
    keys = sorted(k for k in stats if k == STATE_PREFIX or k.startswith(STATE_PREFIX + "/"))
    if source is not None:
        key = f"{STATE_PREFIX}/{source}"
        if key not in stats:
            raise PolicyError(f"no state statistics for source {source!r}; the checkpoint has: {keys or 'none'}")
        return key
    if len(keys) > 1:
        raise PolicyError(f"the checkpoint has state statistics of several sources {keys}; pass source=")
    return keys[0] if keys else None


def _check_obs(obs: Mapping[str, Any]) -> None:
    if not isinstance(obs, Mapping):
        raise PolicyError(f"observation must be a mapping, got {type(obs).__name__}")
    missing = [k for k in ("images", "instruction") if k not in obs]
    if missing:
        raise PolicyError(f"observation lacks {missing}; it needs images, instruction and (optionally) state")
    images = obs["images"]
    if not isinstance(images, Mapping) or not images:
        raise PolicyError("observation 'images' must be a non-empty mapping camera -> (H, W, 3) uint8")
    for cam, img in images.items():
        a = np.asarray(img)
        if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
            raise PolicyError(f"image {cam!r} must be (H, W, 3) uint8, got {a.shape} {a.dtype}")
    if not isinstance(obs["instruction"], str) or not obs["instruction"].strip():
        raise PolicyError("observation 'instruction' must be a non-empty string")


class Policy:
    def __init__(
        self,
        model,
        stats: Mapping[str, NormStats],
        config: InferenceConfig = InferenceConfig(),
        cameras: tuple[str, ...] | None = None,
        embodiment: str | None = None,
        checkpoint: CheckpointFiles | None = None,
        contract: Mapping[str, Any] | None = None,
    ) -> None:
        if ACTION_STATS not in stats:
            raise PolicyError(f"normalisation stats lack {ACTION_STATS!r}; they hold {sorted(stats)}")
        self.model = model.eval()
        self.config = config
        self.stats = dict(stats)
        self.state_key = state_key(self.stats, config.source)
        self.contract = dict(contract or {})
        self.cameras = cameras or (tuple(self.contract["cameras"]) if self.contract.get("cameras") else None)
        self.image_sizes = {k: tuple(v) for k, v in (self.contract.get("image_size") or {}).items()}
        self.embodiment = embodiment
        self.checkpoint = checkpoint
        self.builder = SequenceBuilder.for_model(model)  # a release's own tokenizer when it carried one
        self.device = next(model.parameters()).device
        self.num_steps = config.num_steps or model.config.flow.num_steps
        on_cuda = self.device.type == "cuda"
        self.fused = _switch(config.fused, on_cuda and fused_available(), "fused kernels")
        if self.fused:
            fuse_model(model)
        self.graphed = _switch(config.cuda_graph, on_cuda and cuda_graphs_available(), "CUDA graphs")
        if self.graphed and not config.use_cache:
            raise PolicyError("CUDA graphs replay the cached denoising step; they need use_cache=True")
        self._sampler = GraphedSampler(model) if self.graphed else None

    # -- description ---------------------------------------------------------------------------

    @property
    def metadata(self) -> dict[str, Any]:
        cfg = self.model.config
        return {
            "model": cfg.name,
            "action_dim": cfg.action.action_dim,
            "horizon": cfg.action.horizon,
            "num_steps": self.num_steps,
            "cameras": list(self.cameras) if self.cameras else None,
            "state_dim": self.stats[self.state_key].dim if self.state_key else None,
            "state_key": self.state_key,
            "device": str(self.device),
            "dtype": str(next(self.model.parameters()).dtype).removeprefix("torch."),
            "use_cache": self.config.use_cache,
            "cuda_graph": self.graphed,
            "fused": self.fused,
            "checkpoint": str(self.checkpoint.directory) if self.checkpoint else None,
            "step": self.checkpoint.step if self.checkpoint else None,
            "contract": self.contract or None,
        }

    # -- transforms ----------------------------------------------------------------------------

    def _images(self, images: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.cameras is None:
            return {k: np.asarray(v) for k, v in images.items()}
        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise PolicyError(f"observation lacks cameras {missing}; the policy was trained on {list(self.cameras)}")
        out = {c: np.asarray(images[c]) for c in self.cameras}  # the training order
        for cam, img in out.items():
            want = self.image_sizes.get(cam)
            if want is not None and tuple(img.shape[:2]) != want:
                raise PolicyError(
                    f"camera {cam!r} sends {img.shape[0]}x{img.shape[1]} images; the policy was trained "
                    f"on {want[0]}x{want[1]} (render or resize to that size)"
                )
        return out

    def _state(self, state: Any) -> np.ndarray | None:
        if state is None or self.state_key is None:
            return None
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        stats = self.stats[self.state_key]
        if s.shape != (stats.dim,):
            raise PolicyError(f"state must have {stats.dim} values ({self.state_key}), got {s.shape[0]}")
        if not np.all(np.isfinite(s)):
            raise PolicyError("state has non-finite values")
        return normalize(s, stats).astype(np.float32)

    def _dof_mask(self, obs: Mapping[str, Any]) -> np.ndarray:
        if obs.get("dof_mask") is not None:
            return np.asarray(obs["dof_mask"], dtype=bool)
        return np.asarray(self.stats[ACTION_STATS].valid, dtype=bool)  # the DoFs training saw

    def prepare(self, obs: Mapping[str, Any]):
        """The model batch of one observation (as the data pipeline's action samples, without targets)."""
        _check_obs(obs)
        sample = self.builder.action_sample(
            images=self._images(obs["images"]),
            instruction=obs["instruction"],
            state=self._state(obs.get("state")),
            dof_mask=self._dof_mask(obs),
            embodiment=self.embodiment,
        )
        return self.builder.collate([sample]).to(self.device)

    # -- inference -----------------------------------------------------------------------------

    def sample(self, batch, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised (B, H, A) chunk, by the configured path."""
        if self._sampler is not None:
            return self._sampler.sample(batch, self.num_steps, noise)
        return self.model.sample_actions(batch, num_steps=self.num_steps, noise=noise, use_cache=self.config.use_cache)

    def infer(self, obs: Mapping[str, Any], noise: torch.Tensor | np.ndarray | None = None) -> dict[str, Any]:
        """-> ``{"actions": (H, 26) float32 chunk-relative targets, "timing": {...} ms}``."""
        t0 = time.perf_counter()
        batch = self.prepare(obs)
        if noise is not None:
            noise = torch.as_tensor(np.asarray(noise), dtype=torch.float32, device=self.device).reshape(
                1, self.model.config.action.horizon, self.model.config.action.action_dim
            )
        t1 = time.perf_counter()
        normed = self.sample(batch, noise)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t2 = time.perf_counter()
        actions = unnormalize_chunk(normed[0], self.stats[ACTION_STATS])
        t3 = time.perf_counter()
        return {
            "actions": actions,
            "timing": {
                "prepare_ms": 1e3 * (t1 - t0),
                "model_ms": 1e3 * (t2 - t1),
                "post_ms": 1e3 * (t3 - t2),
                "infer_ms": 1e3 * (t3 - t0),
            },
        }

    # -- text pathway ----------------------------------------------------------------------------

    def answer(self, images: Mapping[str, np.ndarray], question: str, max_new_tokens: int = 64) -> dict[str, Any]:
        """The model's text answer to a question about ``images`` (KV-cached greedy decoding)."""
        if not question.strip():
            raise PolicyError("question must be a non-empty string")
        _check_obs({"images": images, "instruction": question})
        t0 = time.perf_counter()
        sample = self.builder.multimodal_sample(dict(images), question, embodiment=self.embodiment)
        batch = self.builder.collate([sample]).to(self.device)
        ids = self.model.generate_text(batch, max_new_tokens)[0].cpu().tolist()
        pad = self.model.config.tokens.pad
        text = self.builder.tokenizer.decode([i for i in ids if i != pad], skip_special_tokens=True)
        return {"text": text, "timing": {"generate_ms": 1e3 * (time.perf_counter() - t0)}}


def _train_cameras(meta: Mapping[str, Any]) -> tuple[str, ...] | None:
    """Camera order from the trainer's config, when it records one (``cameras`` at any of two depths)."""
    cfg = meta.get("train_config") or {}
    for holder in (cfg, cfg.get("data") or {}):
        cams = holder.get("cameras") if isinstance(holder, Mapping) else None
        if cams:
            return tuple(str(c) for c in cams)
    return None


def load_policy(
    checkpoint: str | Path, config: InferenceConfig = InferenceConfig(), cameras: tuple[str, ...] | None = None
) -> Policy:
    """A :class:`Policy` from a checkpoint folder, a bare model folder, or a run dir (its latest checkpoint)."""
    files = resolve_checkpoint(checkpoint)
    if files.meta.get("policy_type"):  # a LeRobot baseline (policy.train.baseline)
        return load_lerobot_policy(files, str(_device(config.device)))
    if files.stats_path is None:
        raise PolicyError(f"checkpoint {files.directory} has no normalisation stats (norm_stats.json)")
    device = _device(config.device)
    model = WallOSS.from_pretrained(files.model_dir, device=device, dtype=_dtype(config.dtype, device))
    stats = read_norm_stats(files.stats_path)
    return Policy(
        model,
        stats,
        config,
        cameras=cameras or _train_cameras(files.meta),
        checkpoint=files,
        contract=files.meta.get("data_contract"),
    )
