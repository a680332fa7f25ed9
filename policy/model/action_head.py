"""Action-expert input/output: noisy action chunk + flow time in, velocity out.

The noisy chunk, concatenated with the DoF mask so the expert knows which dimensions are real, is
projected to the expert width (as in the official code). The flow time gets a sinusoidal embedding
and then, by ``time_conditioning``:

- "adarms" (default; pi0.5 and the official code's adaRMS option): a 2-layer MLP turns it into the
  condition of every Action-expert norm (scale, shift and residual gate), so time steers every layer;
- "concat" (pi0; the official code without adaRMS): it is concatenated to each action token and
  mixed in by a 2-layer MLP, once, at the input.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from policy.config import ActionExpertConfig


def time_embedding(tau: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """Sinusoidal embedding of tau in [0, 1] with periods spread over [min, max] (pi0): (B,) -> (B, dim)."""
    fraction = torch.linspace(0.0, 1.0, dim // 2, device=tau.device, dtype=torch.float32)
    period = min_period * (max_period / min_period) ** fraction
    angle = 2 * math.pi * tau.float()[:, None] / period
    return torch.cat([angle.sin(), angle.cos()], dim=-1)


class ActionHead(nn.Module):
    def __init__(self, action: ActionExpertConfig) -> None:
        super().__init__()
        width = action.hidden_size
        self.adarms = action.time_conditioning == "adarms"
        self.in_proj = nn.Linear(2 * action.action_dim, width)
        self.time_mlp_in = nn.Linear(width if self.adarms else 2 * width, width)
        self.time_mlp_out = nn.Linear(width, width)
        self.out_proj = nn.Linear(width, action.action_dim)
        self.width = width

    def embed(
        self, noisy: torch.Tensor, dof_mask: torch.Tensor, tau: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """noisy (B, H, A), dof_mask (B, A), tau (B,) -> tokens (B, H, Da), adaRMS cond (B, Da) or None."""
        mask = dof_mask[:, None, :].to(noisy.dtype).expand_as(noisy)
        tokens = self.in_proj(torch.cat([noisy, mask], dim=-1))
        t = time_embedding(tau, self.width).to(tokens.dtype)  # (B, Da)
        if self.adarms:
            return tokens, F.silu(self.time_mlp_out(F.silu(self.time_mlp_in(t))))
        mixed = torch.cat([tokens, t[:, None, :].expand_as(tokens)], dim=-1)
        return self.time_mlp_out(F.silu(self.time_mlp_in(mixed))), None

    def velocity(self, hidden: torch.Tensor) -> torch.Tensor:
        """(B, H, Da) -> (B, H, A), computed in fp32 because the flow loss is tiny."""
        return self.out_proj(hidden).float()
