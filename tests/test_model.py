"""WallOSS on the debug preset: losses, masks, gradients, sampling, persistence (CPU, seconds)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from model_fixtures import debug_config, fixed_noise, make_batch

from policy.batch import TokenType
from policy.config import LossConfig, TextConfig, WallOSSConfig
from policy.errors import PolicyError
from policy.model import WallOSS
from policy.model.flow import noisy_actions
from policy.model.mask import joint_mask
from policy.params import optimizer_params, param_counts
from policy.sequence import SequenceBuilder
from policy.train import OptimConfig, build_optimizer


@pytest.fixture(scope="module")
def builder() -> SequenceBuilder:
    return SequenceBuilder(debug_config())


@pytest.fixture(scope="module")
def model() -> WallOSS:
    torch.manual_seed(0)
    return WallOSS(debug_config()).eval()


@pytest.fixture(scope="module")
def batch(builder):
    return make_batch(builder)


def _forward(model, batch, noise, tau):
    a_tau = noisy_actions(batch.actions, noise, tau)
    with torch.no_grad():
        return model(batch, a_tau, tau)


def test_forward_backward_and_sampling(model, batch):
    cfg = model.config
    out = model.compute_loss(batch)
    assert set(out) == {"loss", "flow", "act_ce", "mm_ce"}
    assert all(torch.isfinite(v) for v in out.values())
    expected = out["flow"] + 0.01 * out["act_ce"] + 0.01 * out["mm_ce"]
    torch.testing.assert_close(out["loss"], expected)
    out["loss"].backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    model.zero_grad(set_to_none=True)

    actions = model.sample_actions(batch, num_steps=10)
    assert actions.shape == (2, cfg.action.horizon, cfg.action.action_dim)
    assert torch.isfinite(actions).all()
    assert (actions[~batch.dof_mask[:, None, :].expand_as(actions)] == 0).all()  # DoFs the robot lacks stay zero


def test_loss_falls_when_overfitting_one_batch(batch):
    torch.manual_seed(0)
    model = WallOSS(debug_config())
    # The tied 151k-row embedding is frozen only to keep this test fast on 2 cores.
    model.decoder.embed_tokens.weight.requires_grad_(False)
    noise, tau = fixed_noise(batch, model.config)
    optimizer = build_optimizer(*optimizer_params(model), OptimConfig(lr=3e-3, muon_lr=2e-2))
    history = []
    for _ in range(8):
        out = model.compute_loss(batch, noise=noise, tau=tau)
        out["loss"].backward()
        optimizer.step()
        optimizer.zero_grad()
        history.append({k: float(v.detach()) for k, v in out.items()})
    first, last = history[0], history[-1]
    # Bias-free action head at a 0.02-std init (as released): slower at first than a model with biases.
    assert last["loss"] < 0.9 * first["loss"]
    for term in ("flow", "act_ce", "mm_ce"):
        assert last[term] < first[term], term


def test_discrete_action_tokens_do_not_change_flow_output(model, builder, batch):
    other = make_batch(builder, codes=(40, 41, 42, -1))  # same sample, other discrete codes
    assert not torch.equal(other.input_ids, batch.input_ids)
    noise, tau = fixed_noise(batch, model.config)
    h1, v1 = _forward(model, batch, noise, tau)
    h2, v2 = _forward(model, other, noise, tau)
    torch.testing.assert_close(v1, v2, rtol=0, atol=1e-6)
    prefix = batch.token_types[0] != TokenType.ACTION_AR
    torch.testing.assert_close(h1[0, prefix], h2[0, prefix], rtol=0, atol=1e-6)  # causal prefix untouched


def test_flow_tokens_do_not_change_vl_stream(model, batch):
    noise, tau = fixed_noise(batch, model.config)
    h1, v1 = _forward(model, batch, noise, tau)
    h2, v2 = _forward(model, batch, noise + 1.0, torch.full_like(tau, 0.9))
    assert not torch.allclose(v1, v2)
    torch.testing.assert_close(h1, h2, rtol=0, atol=0)  # discrete tokens (and all VL tokens) never see flow


def test_flow_tokens_see_the_images(model, batch):
    noise, tau = fixed_noise(batch, model.config)
    _, v1 = _forward(model, batch, noise, tau)
    _, v2 = _forward(model, batch.replace(pixel_values=batch.pixel_values.flip(0)), noise, tau)
    assert (v1[0] - v2[0]).abs().max() > 1e-4


def test_joint_mask_blocks(batch):
    mask = joint_mask(batch.attention_mask, batch.token_types, horizon=4)[0, 0]  # (L+H, L+H)
    length = batch.input_ids.shape[1]
    ar = (batch.token_types[0] == TokenType.ACTION_AR).nonzero().flatten()
    assert len(ar) == 3
    assert not mask[:length, length:].any()  # VL (incl. discrete actions) never sees flow
    assert not mask[length:, ar].any()  # flow never sees discrete actions
    flow = mask[length:, length:]
    assert torch.equal(flow, torch.ones_like(flow).tril())  # flow tokens are causal among themselves (released)
    assert mask[length:, 0].all()  # flow sees the prefix
    assert mask[ar[0], ar[0] - 1] and not mask[ar[0] - 1, ar[0]]  # VL stream is causal


def _vl_grad_norm(model) -> float:
    layer = model.decoder.layers[0]
    total = 0.0
    for p in [*layer.self_attn.parameters(), *layer.mlp.parameters(), *model.model.visual.parameters()]:
        total += 0.0 if p.grad is None else float(p.grad.abs().sum())
    return total


@pytest.mark.parametrize("stop_gradient", [False, True])
def test_flow_loss_gradient_reaches_vl_expert_unless_stopped(batch, stop_gradient):
    torch.manual_seed(0)
    cfg = debug_config()
    model = WallOSS(cfg.replace(loss=LossConfig(stop_gradient=stop_gradient)))
    noise, tau = fixed_noise(batch, cfg)
    model.compute_loss(batch, noise=noise, tau=tau)["flow"].backward()
    action_grad = model.decoder.layers[0].action_expert.self_attn.q_proj.weight.grad
    assert action_grad is not None and action_grad.abs().sum() > 0
    if stop_gradient:
        assert _vl_grad_norm(model) == 0.0
    else:
        assert _vl_grad_norm(model) > 0.0


def test_flow_only_drops_action_ce_gradient(batch):
    cfg = debug_config()
    model = WallOSS(cfg.replace(loss=LossConfig(flow_only=True)))
    out = model.compute_loss(batch)
    assert not out["act_ce"].requires_grad
    torch.testing.assert_close(out["loss"], out["flow"] + 0.01 * out["mm_ce"])


def test_cached_sampling_equals_uncached(model, batch):
    noise, _ = fixed_noise(batch, model.config)
    cached = model.sample_actions(batch, num_steps=4, noise=noise, use_cache=True)
    uncached = model.sample_actions(batch, num_steps=4, noise=noise, use_cache=False)
    torch.testing.assert_close(cached, uncached, rtol=1e-5, atol=1e-5)
    other = model.sample_actions(batch, num_steps=4, noise=noise + 0.5)
    assert not torch.allclose(cached, other)


def test_graph_sampler_bookkeeping_matches_eager_sampling_on_cpu(model, builder, batch):
    """The CUDA-graph path minus the capture: one step per (batch size, prefix length), whose static
    buffers are refilled for each new batch, gives ``sample_actions``' actions."""
    from policy.inference.cuda_graph import GraphedSampler, StaticDenoiser

    sampler = GraphedSampler(model, max_graphs=2, denoiser=StaticDenoiser)
    noise, _ = fixed_noise(batch, model.config)
    still, moved = ([builder.action_sample({}, "go", state=np.full(14, v))] * 2 for v in (0.0, 0.5))
    short, short_moved = builder.collate(still), builder.collate(moved)  # one prefix length, two states
    other = make_batch(builder, seed=1)  # another prefix length
    assert len({batch.input_ids.shape[1], short.input_ids.shape[1], other.input_ids.shape[1]}) == 3
    for b in (batch, short, short_moved, batch, other):  # the 3rd and 4th reuse (and refill) a step
        torch.testing.assert_close(
            sampler.sample(b, 3, noise), model.sample_actions(b, num_steps=3, noise=noise), rtol=0, atol=0
        )
    assert list(sampler.graphs) == [(2, batch.input_ids.shape[1]), (2, other.input_ids.shape[1])]  # LRU kept 2


def test_generate_text_cached_equals_recomputed(model, builder):
    rng = np.random.default_rng(3)
    sample = builder.multimodal_sample({"front": rng.integers(0, 256, (56, 56, 3), dtype=np.uint8)}, "What is here?")
    batch = builder.collate([sample])
    ids = model.generate_text(batch, max_new_tokens=4)
    assert ids.shape == (1, 4)
    # Reference: greedy decoding that re-encodes the whole sequence for every token.
    ref = []
    seq = batch
    for _ in range(4):
        h, _ = model.encode_prefix(seq)
        token = model.lm_head(h[:, -1])[:, : model.config.text.vocab_size].argmax(-1)
        ref.append(token)
        nxt = seq.position_ids.amax(dim=(0, 2)) + 1
        seq = seq.replace(
            input_ids=torch.cat([seq.input_ids, token[:, None]], 1),
            token_types=torch.cat([seq.token_types, torch.zeros_like(token)[:, None]], 1),
            attention_mask=torch.cat([seq.attention_mask, torch.ones_like(token, dtype=torch.bool)[:, None]], 1),
            position_ids=torch.cat([seq.position_ids, nxt[None, :, None].expand(3, -1, 1)], 2),
        )
    ref = torch.stack(ref, 1)
    end = model.config.tokens
    stop = ((ref == end.im_end) | (ref == end.pad)).long()
    ref = ref.masked_fill((stop.cumsum(1) - stop) > 0, end.pad)
    assert torch.equal(ids, ref)


def test_save_load_round_trip(model, batch, tmp_path):
    model.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["config.json", "model.safetensors"]
    loaded = WallOSS.from_pretrained(tmp_path / "ckpt").eval()
    assert loaded.config == model.config
    noise, tau = fixed_noise(batch, model.config)
    torch.testing.assert_close(_forward(loaded, batch, noise, tau), _forward(model, batch, noise, tau), rtol=0, atol=0)
    assert loaded.lm_head.weight is loaded.decoder.embed_tokens.weight  # tying survives the round trip


def test_from_pretrained_rejects_missing_dir(tmp_path):
    with pytest.raises(PolicyError, match="config.json"):
        WallOSS.from_pretrained(tmp_path)


def test_param_counts_on_meta_device():
    counts = param_counts(WallOSSConfig.preset("wall-oss-0.5"))
    assert counts["vision_tower"] == 668_684_288  # Qwen2.5-VL-3B's ViT
    assert counts["vl_expert"] == 3_754_622_976  # Qwen2.5-VL-3B-Instruct (tied head) unchanged
    assert counts["total"] == counts["vl_expert"] + counts["action_expert"]  # = the release, see test_wall_oss_release


def test_presets_and_config_json_round_trip():
    assert {"debug", "wall-oss-0.5"} <= set(WallOSSConfig.presets())
    full = WallOSSConfig.preset("wall-oss-0.5")
    assert (full.text.hidden_size, full.text.num_layers, full.text.num_kv_heads) == (2048, 36, 2)
    assert full.vision.fullatt_block_indexes == (7, 15, 23, 31)
    assert WallOSSConfig.from_dict(full.to_dict()) == full
    assert full.action.horizon == 32 and full.with_fps(50).action.horizon == 50
    with pytest.raises(PolicyError, match="debug"):
        WallOSSConfig.preset("nope")
    with pytest.raises(PolicyError, match="mrope_section"):
        debug_config(text=TextConfig(hidden_size=128, num_heads=4, num_kv_heads=2))


def test_generate_text_on_a_padded_batch_matches_one_by_one(model, builder):
    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (56, 56, 3), dtype=np.uint8)
    short = builder.multimodal_sample({}, "Hi")
    long = builder.multimodal_sample({"front": img}, "Point to the red cube on the left of the table.")
    together = model.generate_text(builder.collate([short, long]), max_new_tokens=3)
    alone = torch.cat([model.generate_text(builder.collate([s]), max_new_tokens=3) for s in (short, long)])
    assert torch.equal(together, alone)


def test_sampling_with_padding_matches_unpadded(model, builder, batch):
    """The right-padded action row gives the same actions as when sampled alone."""
    noise, _ = fixed_noise(batch, model.config)
    rng = np.random.default_rng(5)
    long_prompt = builder.multimodal_sample({"front": rng.integers(0, 256, (56, 56, 3), dtype=np.uint8)}, "x " * 80)
    action_row = builder.collate([builder.action_sample({}, "go", state=np.zeros(14))])
    padded = builder.collate([builder.action_sample({}, "go", state=np.zeros(14)), long_prompt])
    assert padded.attention_mask[0].sum() < padded.attention_mask.shape[1]
    alone = model.sample_actions(action_row, num_steps=3, noise=noise[:1])
    both = model.sample_actions(padded, num_steps=3, noise=noise)
    torch.testing.assert_close(both[:1], alone, rtol=1e-5, atol=1e-5)


def test_flow_time_reaches_the_action_expert_through_its_tokens(model, batch):
    noise, tau = fixed_noise(batch, model.config)
    _, v1 = _forward(model, batch, noise, tau)
    _, v2 = _forward(model, batch, noise, tau * 0.5)
    assert not torch.allclose(v1, v2)


def test_sampler_integrates_to_the_training_bound(model, batch):
    """10 Euler steps with t from 0 to s = 0.999 (the release): the step is s / n, not 1 / n."""
    noise, _ = fixed_noise(batch, model.config)
    seen = []
    original = model.action_head.embed

    def spy(x, dof, tau):
        seen.append(float(tau[0]))
        return original(x, dof, tau)

    model.action_head.embed = spy
    try:
        model.sample_actions(batch, noise=noise)
    finally:
        del model.action_head.embed
    steps = model.config.flow.num_steps
    assert steps == 10
    torch.testing.assert_close(torch.tensor(seen[-steps:]), torch.arange(steps) * 0.999 / steps)


def test_bf16_build_runs_losses_and_sampling(batch):
    model = WallOSS.build(debug_config(), dtype=torch.bfloat16)
    assert model.decoder.layers[0].self_attn.q_proj.weight.dtype == torch.bfloat16
    out = model.compute_loss(batch)
    assert all(torch.isfinite(v) for v in out.values())
    out["loss"].backward()
    actions = model.sample_actions(batch.to("cpu", torch.bfloat16), num_steps=2)
    assert actions.dtype == torch.float32 and torch.isfinite(actions).all()


def test_split_attention_equals_one_joint_attention_over_the_sequence(model, batch):
    """The per-stream computation is exactly one SDPA over [VL, flow] with the joint MoT mask."""
    import torch.nn.functional as F

    from policy.model.mask import flow_mask, vl_mask
    from policy.model.mot import _attn_in, _attn_out
    from policy.model.rope import text_positions

    torch.manual_seed(0)
    cfg, layer = model.config, model.decoder.layers[0]
    horizon = cfg.action.horizon
    x_vl = torch.randn(2, batch.input_ids.shape[1], cfg.text.hidden_size)
    x_act = torch.randn(2, horizon, cfg.action.hidden_size)
    rope_vl = model.decoder.rotary_emb(batch.position_ids)
    rope_act = model.decoder.rotary_emb(text_positions(batch.flow_position, horizon))
    with torch.no_grad():
        out_vl, out_act, _ = layer(
            x_vl,
            x_act,
            rope_vl,
            rope_act,
            vl_mask(batch.attention_mask),
            flow_mask(batch.attention_mask, batch.token_types, horizon),
        )
        q1, k1, v1 = _attn_in(layer, x_vl, rope_vl)
        q2, k2, v2 = _attn_in(layer.action_expert, x_act, rope_act)
        mask = joint_mask(batch.attention_mask, batch.token_types, horizon)
        o = F.scaled_dot_product_attention(
            torch.cat([q1, q2], 2), torch.cat([k1, k2], 2), torch.cat([v1, v2], 2), attn_mask=mask, enable_gqa=True
        )
        length = x_vl.shape[1]
        ref_vl = _attn_out(layer, x_vl, o[:, :, :length])
        ref_act = _attn_out(layer.action_expert, x_act, o[:, :, length:])
    torch.testing.assert_close(out_vl, ref_vl, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out_act, ref_act, rtol=1e-5, atol=1e-5)
