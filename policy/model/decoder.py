"""The MoT decoder: Qwen2.5-VL's text decoder (the VL expert) with an Action expert in every layer."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from policy.config import WallOSSConfig
from policy.model.mot import KV, MoTLayer
from policy.model.norm import RMSNorm
from policy.model.rope import MRoPE


@dataclass(frozen=True)
class StreamInput:
    """One stream's input to the decoder: its embedded tokens, their M-RoPE positions and attention mask.

    The VL stream's mask is (B, 1, L, P + L) over [cached, new] VL keys; the flow stream's is
    (B, 1, H, P + L + H) over [VL keys, flow keys] (:mod:`policy.model.mask`).
    """

    tokens: torch.Tensor  # (B, L, D) VL tokens or (B, H, Da) flow tokens
    positions: torch.Tensor  # (3, B, L)
    mask: torch.Tensor


class MoTDecoder(nn.Module):
    """``embed_tokens``/``layers``/``norm`` keep Qwen2.5-VL names (``model.language_model.*``);
    ``action_norm`` is the Action expert's final norm."""

    def __init__(self, config: WallOSSConfig) -> None:
        super().__init__()
        text, action = config.text, config.action
        self.embed_tokens = nn.Embedding(config.total_vocab_size, text.hidden_size)
        self.layers = nn.ModuleList([MoTLayer(text, action) for _ in range(text.num_layers)])
        self.norm = RMSNorm(text.hidden_size, text.rms_norm_eps)
        self.action_norm = RMSNorm(action.hidden_size, text.rms_norm_eps)
        self.rotary_emb = MRoPE(text.head_dim, text.rope_theta, text.mrope_section)

    def forward(
        self,
        vl: StreamInput | None = None,
        act: StreamInput | None = None,
        past: list[KV] | None = None,
        stop_gradient: bool = False,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, list[KV]]:
        """-> final-normed VL hidden (B, L, D), action hidden (B, H, Da), per-layer VL keys/values.

        Either stream may be absent: only ``vl`` encodes a prefix (or decodes text tokens after
        ``past``); only ``act`` runs a denoising step over the cached prefix ``past``.
        """
        x_vl = vl.tokens if vl is not None else None
        x_act = act.tokens if act is not None else None
        rope_vl = self.rotary_emb(vl.positions) if vl is not None else None
        rope_act = self.rotary_emb(act.positions) if act is not None else None
        mask_vl = vl.mask if vl is not None else None
        mask_act = act.mask if act is not None else None
        cache: list[KV] = []
        for i, layer in enumerate(self.layers):
            x_vl, x_act, kv = layer(
                x_vl,
                x_act,
                rope_vl=rope_vl,
                rope_act=rope_act,
                mask_vl=mask_vl,
                mask_act=mask_act,
                past=None if past is None else past[i],
                stop_gradient=stop_gradient,
            )
            cache.append(kv)
        h_vl = self.norm(x_vl) if x_vl is not None else None
        h_act = self.action_norm(x_act) if x_act is not None else None
        return h_vl, h_act, cache
