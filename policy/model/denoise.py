"""The flow denoising step, written once: one Action-expert pass over the cached prefix keys/values.

``WallOSS.sample_actions`` (eager) and :class:`policy.inference.cuda_graph.GraphedSampler` (the
step captured as a CUDA graph) both sample through :func:`sample_cached`; they differ only in how
the step runs, never in what it computes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch

from policy.batch import Batch
from policy.config import WallOSSConfig
from policy.model import flow
from policy.model.decoder import StreamInput
from policy.model.mask import flow_mask
from policy.model.mot import KV
from policy.model.rope import text_positions

VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x (B, H, A), tau (B,)) -> (B, H, A)


def flow_layout(batch: Batch, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions (3, B, H) of the flow tokens (right after the prefix) and their mask (B, 1, H, L + H)."""
    return text_positions(batch.flow_position, horizon), flow_mask(batch.attention_mask, batch.token_types, horizon)


@dataclass
class DenoiseInputs:
    """What every denoising step of one batch reads besides the noisy chunk and the flow time."""

    cache: list[KV]  # per layer, the prefix keys/values (B, kv_heads, L, hd)
    positions: torch.Tensor  # (3, B, H)
    mask: torch.Tensor  # (B, 1, H, L + H)
    dof_mask: torch.Tensor  # (B, A)

    @classmethod
    def for_batch(cls, batch: Batch, cache: list[KV], horizon: int) -> DenoiseInputs:
        return cls(cache, *flow_layout(batch, horizon), batch.dof_mask)

    def clone(self) -> DenoiseInputs:
        """Copies this object owns (a CUDA graph's static input buffers)."""
        return DenoiseInputs(
            [(k.clone(), v.clone()) for k, v in self.cache],
            self.positions.clone(),
            self.mask.clone(),
            self.dof_mask.clone(),
        )

    def copy_(self, other: DenoiseInputs) -> None:
        """Overwrite these tensors in place with ``other``'s values (same shapes)."""
        for (k_s, v_s), (k, v) in zip(self.cache, other.cache, strict=True):
            k_s.copy_(k)
            v_s.copy_(v)
        self.positions.copy_(other.positions)
        self.mask.copy_(other.mask)
        self.dof_mask.copy_(other.dof_mask)


def denoise_step(model, inputs: DenoiseInputs, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """The velocity (B, H, A) of a WallOSS ``model`` at noisy chunk ``x`` (B, H, A) and flow time ``tau`` (B,)."""
    tokens = model.action_head.embed(x.to(model.action_head.dtype), inputs.dof_mask, tau)
    _, h_act, _ = model.decoder(act=StreamInput(tokens, inputs.positions, inputs.mask), past=inputs.cache)
    return model.action_head.velocity(h_act)


def initial_noise(config: WallOSSConfig, batch: Batch, noise: torch.Tensor | None = None) -> torch.Tensor:
    """The flow's start (B, H, A) in float32: ``noise`` as given, else standard normal."""
    shape = (batch.batch_size, config.action.horizon, config.action.action_dim)
    return torch.randn(shape, device=batch.input_ids.device) if noise is None else noise.float()


def sample_cached(
    model,
    batch: Batch,
    num_steps: int,
    noise: torch.Tensor | None = None,
    make_step: Callable[[DenoiseInputs], VelocityFn] | None = None,
) -> torch.Tensor:
    """Encode the prefix once, then Euler-integrate from noise (t = 0) to t = s -> normalised actions
    (B, H, A); masked DoFs are 0. ``make_step(inputs)`` gives the velocity function of the batch's
    :class:`DenoiseInputs` (default: :func:`denoise_step`, run eagerly)."""
    cfg = model.config
    noise = initial_noise(cfg, batch, noise)
    _, cache = model.encode_prefix(batch)
    inputs = DenoiseInputs.for_batch(batch, cache, cfg.action.horizon)
    step = functools.partial(denoise_step, model, inputs) if make_step is None else make_step(inputs)
    actions = flow.euler_sample(step, noise, num_steps, end=cfg.flow.time_scale)
    return actions * batch.dof_mask[:, None, :]
