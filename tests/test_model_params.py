"""Parameter groups: Muon for the experts' matrices, AdamW for the rest."""

from __future__ import annotations

import torch

from model_fixtures import debug_config
from policy.model import WallOSS
from policy.params import make_optimizers, param_groups


def test_muon_gets_expert_matrices_and_adamw_the_rest():
    model = WallOSS(debug_config())
    groups = param_groups(model)
    muon = {n for n, _ in groups.muon}
    adamw = {n for n, _ in groups.adamw}
    assert "model.language_model.layers.0.self_attn.q_proj.weight" in muon
    assert "model.language_model.layers.1.action_expert.mlp.down_proj.weight" in muon
    assert "model.language_model.embed_tokens.weight" in adamw  # (tied with the LM head)
    assert "model.visual.patch_embed.proj.weight" in adamw
    assert "model.language_model.layers.0.action_expert.input_layernorm.dense.weight" in adamw
    assert "action_head.in_proj.weight" in adamw
    assert all(p.ndim == 2 for _, p in groups.muon)
    n_params = sum(1 for _ in model.parameters())
    assert len(muon) + len(adamw) == n_params and not muon & adamw
    muon_opt, adamw_opt = make_optimizers(model)
    assert isinstance(muon_opt, torch.optim.Muon) and isinstance(adamw_opt, torch.optim.AdamW)
