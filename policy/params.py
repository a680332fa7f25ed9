"""Parameter groups (Muon vs AdamW) and parameter counts.

Muon takes the 2-D attention and MLP matrices of both experts (q/k/v/o, gate/up/down), as in the
report. AdamW takes everything else: embeddings and LM head, the whole vision tower (patch
embedding, ViT blocks and merger: it is a pretrained encoder whose update scale we leave to
AdamW, like the visual embeddings in the report), norms, biases, and the action head's
input/time/output projections (``w1``/``w2``/``w3``/``action_proj_back``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from policy.config import WallOSSConfig

_MUON_LEAVES = (
    "q_proj.weight",
    "k_proj.weight",
    "v_proj.weight",
    "o_proj.weight",
    "gate_proj.weight",
    "up_proj.weight",
    "down_proj.weight",
)
_DECODER_LAYERS = "model.language_model.layers."


@dataclass
class ParamGroups:
    muon: list[tuple[str, nn.Parameter]]
    adamw: list[tuple[str, nn.Parameter]]


def is_muon_param(name: str, param: torch.Tensor) -> bool:
    return param.ndim == 2 and name.startswith(_DECODER_LAYERS) and name.endswith(_MUON_LEAVES)


def param_groups(model: nn.Module) -> ParamGroups:
    """Split trainable parameters; tied weights appear once (``named_parameters`` de-duplicates)."""
    muon, adamw = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (muon if is_muon_param(name, p) else adamw).append((name, p))
    return ParamGroups(muon=muon, adamw=adamw)


def optimizer_params(model: nn.Module) -> tuple[list[nn.Parameter], list[dict]]:
    """(Muon params, AdamW param groups) for ``policy.train.build_optimizer``.

    Norms and biases (1-D) get no weight decay. ``fused`` AdamW: one kernel per step instead of a
    Python loop, ~10x cheaper on the 150k-row embedding on CPU.
    """
    groups = param_groups(model)
    decay = [p for _, p in groups.adamw if p.ndim >= 2]
    no_decay = [p for _, p in groups.adamw if p.ndim < 2]
    adamw = [{"params": decay, "fused": True}, {"params": no_decay, "weight_decay": 0.0, "fused": True}]
    return [p for _, p in groups.muon], adamw


def param_counts(config: WallOSSConfig) -> dict[str, int]:
    """Parameter counts built on the meta device (no memory allocated).

    Keys: total, vision_tower, vl_expert (vision tower + text decoder + LM head: the Qwen2.5-VL part,
    incl. the appended action-code rows), action_expert (its layers, final norm and action head).
    """
    from policy.model.wall_oss import WallOSS

    with torch.device("meta"):
        model = WallOSS(config)
    counts = {"total": 0, "vision_tower": 0, "vl_expert": 0, "action_expert": 0}
    for name, p in model.named_parameters():
        n = p.numel()
        counts["total"] += n
        if ".action_expert." in name or name.startswith(("action_head.", "model.language_model.action_norm.")):
            counts["action_expert"] += n
        else:
            counts["vl_expert"] += n
            counts["vision_tower"] += n if name.startswith("model.visual.") else 0
    return counts
