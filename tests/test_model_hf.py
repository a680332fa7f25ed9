"""Loading a tiny Qwen2.5-VL checkpoint (built and saved here with transformers) into the VL expert."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from model_fixtures import debug_config
from safetensors.torch import load_file, save_file
from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration

from policy.config import WallOSSConfig
from policy.errors import PolicyError
from policy.model import WallOSS
from policy.model.hf_loading import is_action_key
from policy.sequence import SequenceBuilder

TINY_TEXT = dict(
    hidden_size=64,
    num_hidden_layers=2,
    num_attention_heads=4,
    num_key_value_heads=2,
    intermediate_size=96,
    vocab_size=151936,
    rope_theta=1_000_000.0,
    rope_scaling={"type": "mrope", "mrope_section": [2, 3, 3]},
    rms_norm_eps=1e-6,
    tie_word_embeddings=True,
)
TINY_VISION = dict(
    depth=2,
    hidden_size=32,
    intermediate_size=48,
    num_heads=2,
    out_hidden_size=64,
    fullatt_block_indexes=[1],
    window_size=112,
    patch_size=14,
    spatial_merge_size=2,
    temporal_patch_size=2,
    tokens_per_second=2,
)


@pytest.fixture(scope="module")
def hf_dir(tmp_path_factory):
    """``save_pretrained`` output: transformers 4.57 writes the hub naming (``model.layers.*`` / ``visual.*``)."""
    torch.manual_seed(0)
    config = Qwen2_5_VLConfig(text_config=TINY_TEXT, vision_config=TINY_VISION, tie_word_embeddings=True)
    model = Qwen2_5_VLForConditionalGeneration(config).eval()
    path = tmp_path_factory.mktemp("tiny_qwen")
    model.save_pretrained(path, safe_serialization=True)
    return path


@pytest.fixture(scope="module")
def module_naming_dir(hf_dir, hf_model, tmp_path_factory):
    """The same weights under transformers-4.57 module names (``model.language_model.*`` / ``model.visual.*``)."""
    path = tmp_path_factory.mktemp("tiny_qwen_457")
    state = {k: v.clone() for k, v in hf_model.state_dict().items() if k != "lm_head.weight"}  # tied
    save_file(state, str(path / "model.safetensors"), metadata={"format": "pt"})
    (path / "config.json").write_text((hf_dir / "config.json").read_text())
    return path


@pytest.fixture(scope="module")
def hf_model(hf_dir):
    return Qwen2_5_VLForConditionalGeneration.from_pretrained(hf_dir, attn_implementation="sdpa").eval()


@pytest.fixture(scope="module")
def wall(hf_dir):
    return WallOSS.from_qwen2_5_vl(hf_dir, config=debug_config()).eval()


def test_fixtures_cover_both_key_namings(hf_dir, module_naming_dir):
    hub = load_file(str(hf_dir / "model.safetensors")).keys()
    assert any(k.startswith("model.layers.") for k in hub) and any(k.startswith("visual.") for k in hub)
    modern = load_file(str(module_naming_dir / "model.safetensors")).keys()
    assert any(k.startswith("model.language_model.layers.") for k in modern)
    assert any(k.startswith("model.visual.") for k in modern)


@pytest.mark.parametrize("which", ["hf_dir", "module_naming_dir"])
def test_only_action_expert_keys_are_missing(request, which):
    model = WallOSS.from_qwen2_5_vl(request.getfixturevalue(which), config=debug_config())
    report = model.load_report
    assert report.missing and all(is_action_key(k) for k in report.missing)
    assert report.unexpected == []
    assert report.resized == ["model.language_model.embed_tokens.weight"]  # + the action-code rows
    cfg = model.config
    assert (cfg.text.hidden_size, cfg.text.num_layers, cfg.vision.hidden_size) == (64, 2, 32)
    assert cfg.action == debug_config().action


def test_vl_dims_come_from_checkpoint_and_action_expert_from_the_release(hf_dir):
    cfg = WallOSS.from_qwen2_5_vl(hf_dir).config
    assert cfg.text.mrope_section == (2, 3, 3)
    assert cfg.action == WallOSSConfig.preset("wall-oss-0.5").action


def _prompt(builder: SequenceBuilder, with_image: bool):
    rng = np.random.default_rng(0)
    images = {"front": rng.integers(0, 256, (56, 84, 3), dtype=np.uint8)} if with_image else {}
    return builder.collate([builder.multimodal_sample(images, "Describe the scene.")])


@pytest.mark.parametrize("with_image", [False, True])
def test_vl_logits_match_transformers(wall, hf_model, with_image):
    batch = _prompt(SequenceBuilder(wall.config), with_image)
    with torch.no_grad():
        h, _ = wall.encode_prefix(batch)
        ours = wall.lm_head(h)[..., : wall.config.text.vocab_size]
        kwargs = {"pixel_values": batch.pixel_values, "image_grid_thw": batch.image_grid_thw} if with_image else {}
        theirs = hf_model(input_ids=batch.input_ids, attention_mask=batch.attention_mask.long(), **kwargs).logits
    torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-4)


def test_positions_match_transformers_rope_index(wall, hf_model):
    batch = _prompt(SequenceBuilder(wall.config), with_image=True)
    positions, _ = hf_model.model.get_rope_index(
        batch.input_ids, batch.image_grid_thw, None, batch.attention_mask.long()
    )
    assert torch.equal(positions, batch.position_ids)


def test_not_a_qwen_directory_is_rejected(tmp_path, hf_dir):
    with pytest.raises(PolicyError, match="config.json"):
        WallOSS.from_qwen2_5_vl(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({**json.loads((hf_dir / "config.json").read_text())}))
    with pytest.raises(PolicyError, match="safetensors"):
        WallOSS.from_qwen2_5_vl(tmp_path, config=debug_config())
