"""RMSNorm for the VL expert and adaptive RMSNorm (time-conditioned) for the Action expert."""

from __future__ import annotations

import torch
from torch import nn


def _rms(x: torch.Tensor, eps: float) -> torch.Tensor:
    x = x.float()
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps)


class RMSNorm(nn.Module):
    """Qwen2's RMSNorm (fp32 statistics, learned gain); returns ``(y, None)`` like AdaRMSNorm."""

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> tuple[torch.Tensor, None]:
        return self.weight * _rms(x, self.eps).to(x.dtype), None


class AdaRMSNorm(nn.Module):
    """RMSNorm whose scale, shift and residual gate come from the flow-time embedding (pi0.5's adaRMS).

    The projection starts at zero weight with bias (scale 0, shift 0, gate 1), so at initialisation
    the Action expert is a plain pre-norm transformer block and time enters only through training.
    """

    def __init__(self, dim: int, cond_dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.dense = nn.Linear(cond_dim, 3 * dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.dense.weight)
        with torch.no_grad():
            self.dense.bias.zero_()
            self.dense.bias[2 * self.dense.out_features // 3 :] = 1.0

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale, shift, gate = self.dense(cond).unsqueeze(1).chunk(3, dim=-1)  # each (B, 1, D)
        y = _rms(x, self.eps) * (1 + scale.float()) + shift.float()
        return y.to(x.dtype), gate.to(x.dtype)
