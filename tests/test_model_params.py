"""Parameter groups: Muon for the experts' matrices, AdamW for the rest."""

from __future__ import annotations

import torch
from model_fixtures import debug_config

from policy.model import WallOSS
from policy.params import optimizer_params, param_groups
from policy.train import build_optimizer


def test_muon_gets_expert_matrices_and_adamw_the_rest():
    model = WallOSS(debug_config())
    groups = param_groups(model)
    muon = {n for n, _ in groups.muon}
    adamw = {n for n, _ in groups.adamw}
    assert "model.language_model.layers.0.self_attn.q_proj.weight" in muon
    assert "model.language_model.layers.1.action_expert.mlp.down_proj.weight" in muon
    assert "model.language_model.embed_tokens.weight" in adamw  # (tied with the LM head)
    assert "model.visual.patch_embed.proj.weight" in adamw
    assert "model.language_model.layers.0.action_expert.input_layernorm.weight" in adamw
    assert "action_head.w1.weight" in adamw and "action_head.action_proj_back.weight" in adamw
    assert all(p.ndim == 2 for _, p in groups.muon)
    n_params = sum(1 for _ in model.parameters())
    assert len(muon) + len(adamw) == n_params and not muon & adamw
    muon_params, adamw_groups = optimizer_params(model)
    assert {id(p) for p in muon_params} == {id(p) for _, p in groups.muon}
    assert all(g["weight_decay"] == 0.0 for g in adamw_groups if all(p.ndim < 2 for p in g["params"]))
    muon_opt, adamw_opt = build_optimizer(muon_params, adamw_groups).optimizers
    assert isinstance(muon_opt, torch.optim.Muon) and isinstance(adamw_opt, torch.optim.AdamW)
