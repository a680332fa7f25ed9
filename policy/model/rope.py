"""Multimodal rotary position embedding (M-RoPE) of Qwen2.5-VL.

Each token has a (t, h, w) position; the head dim's rotary frequencies are split into three
sections that rotate by t, h and w respectively. Text tokens have t = h = w, which makes it
ordinary 1-D RoPE.
"""

from __future__ import annotations

import torch
from torch import nn


class MRoPE(nn.Module):
    def __init__(self, head_dim: int, theta: float, section: tuple[int, int, int]) -> None:
        super().__init__()
        inv_freq = 1.0 / theta ** (torch.arange(0, head_dim, 2, dtype=torch.float32) / head_dim)
        self.register_buffer("inv_freq", inv_freq, persistent=False)
        self.section = tuple(section)

    def forward(self, position_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """position_ids (3, B, L) -> cos, sin (B, 1, L, head_dim) in fp32."""
        freqs = position_ids.float()[..., None] * self.inv_freq.float()  # (3, B, L, hd/2)
        # Frequency band i takes its angle from axis t, h or w according to the sections.
        bands = freqs.split(list(self.section), dim=-1)
        freqs = torch.cat([band[i] for i, band in enumerate(bands)], dim=-1)  # (B, L, hd/2)
        emb = torch.cat([freqs, freqs], dim=-1)[:, None]  # (B, 1, L, hd)
        return emb.cos(), emb.sin()


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([-x2, x1], dim=-1)


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x (B, heads, L, hd)."""
    return (x * cos + rotate_half(x) * sin).to(x.dtype)


def text_positions(start: torch.Tensor, length: int) -> torch.Tensor:
    """1-D positions ``start[b] + arange(length)`` on all three axes: (B,) -> (3, B, length)."""
    pos = start[:, None] + torch.arange(length, device=start.device)
    return pos.unsqueeze(0).expand(3, -1, -1)
