"""The report's gradient analysis: which loss shapes the VL backbone (§2.2.1, "roughly 5%" for flow).

Definition. Let theta_VL be every VL-expert parameter (vision tower, embeddings / LM head and the
text decoder's own weights — everything that is not the Action expert, its norm or the action
head) and, for each loss term k in {flow, act_ce, mm_ce}, let

    g_k = d(w_k L_k) / d theta_VL          (w_k: the term's weight in the total loss)

computed with ``torch.autograd.grad`` on that weighted term alone, over the same forward pass the
step trains on. The reported share of term k is its gradient-norm share

    share_k = ||g_k||_2 / sum_j ||g_j||_2,          sum_k share_k = 1

(norms over all VL-expert parameters concatenated). A term that does not reach the backbone
(stop-gradient for flow, flow-only for act_ce) has g_k = 0 and so share 0. The shares describe the
raw gradient before clipping and before Muon's orthogonalisation; ``grad_cos_*`` (cosine of g_k with
the full gradient sum_j g_j) is logged beside them to show whether the terms pull together.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from policy.model.hf_loading import is_action_key

TERMS = ("flow", "act_ce", "mm_ce")


def vl_expert_params(model: nn.Module) -> list[torch.Tensor]:
    """Everything but the Action expert's layers, final norm and head (the Qwen2.5-VL part)."""
    return [p for name, p in model.named_parameters() if p.requires_grad and not is_action_key(name)]


def term_weights(loss_config) -> dict[str, float]:
    """Each term's weight in the total loss; 0 for a term the configuration removes from it."""
    return {
        "flow": float(loss_config.flow_weight),
        "act_ce": 0.0 if loss_config.flow_only else float(loss_config.act_ce_weight),
        "mm_ce": float(loss_config.mm_ce_weight),
    }


def gradient_shares(
    losses: Mapping[str, torch.Tensor], weights: Mapping[str, float], params: list[torch.Tensor]
) -> dict[str, float]:
    """``grad_share_<term>``, ``grad_norm_vl_<term>`` and ``grad_cos_<term>`` for each term.

    The graph is retained, so the caller's ``backward()`` of the total loss still works afterwards.
    """
    grads: dict[str, list[torch.Tensor]] = {}
    for term in TERMS:
        loss = losses[term]
        w = weights.get(term, 0.0)
        if w == 0.0 or not loss.requires_grad:
            grads[term] = [torch.zeros_like(p) for p in params]
            continue
        got = torch.autograd.grad(w * loss, params, retain_graph=True, allow_unused=True)
        grads[term] = [torch.zeros_like(p) if g is None else g.detach() for p, g in zip(params, got, strict=True)]
    flat = {t: torch.cat([g.reshape(-1).float() for g in gs]) for t, gs in grads.items()}  # (P,)
    norms = {t: float(v.norm()) for t, v in flat.items()}
    total_norm = sum(norms.values())
    full = sum(flat.values())
    full_norm = float(full.norm())
    out: dict[str, float] = {}
    for t in TERMS:
        out[f"grad_share_{t}"] = norms[t] / total_norm if total_norm > 0 else 0.0
        out[f"grad_norm_vl_{t}"] = norms[t]
        denom = norms[t] * full_norm
        out[f"grad_cos_{t}"] = float(flat[t] @ full) / denom if denom > 0 else 0.0
    return out
