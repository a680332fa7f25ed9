"""Shared builders for the model tests: the debug preset, a fixed two-sample batch."""

from __future__ import annotations

import numpy as np
import torch

from policy.batch import Batch
from policy.config import WallOSSConfig
from policy.sequence import SequenceBuilder


def debug_config(**changes) -> WallOSSConfig:
    return WallOSSConfig.preset("debug").replace(**changes)


def image(rng: np.random.Generator, h: int = 48, w: int = 64) -> np.ndarray:
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def make_batch(builder: SequenceBuilder, seed: int = 0, codes=(1, 2, 3, -1)) -> Batch:
    """An action sample with two cameras + discrete codes, and a grounding sample (no actions)."""
    rng = np.random.default_rng(seed)
    cfg = builder.config
    horizon, dim = cfg.action.horizon, cfg.action.action_dim
    dof = np.ones(dim, dtype=bool)
    dof[20:] = False  # a bimanual robot without base, lift and head
    action = builder.action_sample(
        {"front": image(rng), "wrist": image(rng)},
        "pick up the red cube",
        state=rng.uniform(-1, 1, 14),
        actions=rng.normal(size=(horizon - 4, dim)).clip(-1, 1),
        dof_mask=dof,
        action_codes=np.asarray(codes),
        rng=rng,
    )
    grounding = builder.multimodal_sample({"front": image(rng)}, "Point to the cube.", "<point>[12,30]</point>")
    return builder.collate([action, grounding])


def fixed_noise(batch: Batch, cfg: WallOSSConfig, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(batch.batch_size, cfg.action.horizon, cfg.action.action_dim, generator=g)
    tau = torch.rand(batch.batch_size, generator=g) * 0.999
    return noise, tau


# -- released Wall-OSS-0.5 layouts, written by hand from the release's key names ----------------

TINY_RELEASE = dict(
    text=32,
    layers=2,
    heads=4,
    kv_heads=2,
    vl_mlp=64,
    act=16,
    act_mlp=32,
    vocab=320,
    vit=16,
    vit_mlp=24,
    vit_heads=2,
    depth=2,
    patch=14,
    merge=2,
    temporal=2,
)


def release_tensors(d: dict = TINY_RELEASE, seed: int = 0) -> dict[str, torch.Tensor]:
    """Original-snapshot keys and shapes (LeRobot's WallOSS05Model), random values."""
    g = torch.Generator().manual_seed(seed)

    def r(*shape):
        return torch.randn(*shape, generator=g)

    head_dim = d["text"] // d["heads"]
    qkv = (d["heads"] + 2 * d["kv_heads"]) * head_dim
    vit, merged = d["vit"], d["vit"] * d["merge"] ** 2
    t = {"visual.patch_embed.proj.weight": r(vit, 3, d["temporal"], d["patch"], d["patch"])}
    for b in range(d["depth"]):
        p = f"visual.blocks.{b}."
        t |= {
            p + "norm1.weight": r(vit),
            p + "norm2.weight": r(vit),
            p + "attn.qkv.weight": r(3 * vit, vit),
            p + "attn.qkv.bias": r(3 * vit),
            p + "attn.proj.weight": r(vit, vit),
            p + "attn.proj.bias": r(vit),
            p + "mlp.gate_up_proj.weight": r(2 * d["vit_mlp"], vit),
            p + "mlp.gate_up_proj.bias": r(2 * d["vit_mlp"]),
            p + "mlp.down_proj.weight": r(vit, d["vit_mlp"]),
            p + "mlp.down_proj.bias": r(vit),
        }
    t |= {
        "visual.merger.ln_q.weight": r(vit),
        "visual.merger.mlp.0.weight": r(merged, merged),
        "visual.merger.mlp.0.bias": r(merged),
        "visual.merger.mlp.2.weight": r(d["text"], merged),
        "visual.merger.mlp.2.bias": r(d["text"]),
        "model.embed_tokens.weight": r(d["vocab"], d["text"]),
    }
    widths, mlps = (d["text"], d["act"]), (d["vl_mlp"], d["act_mlp"])
    for i in range(d["layers"]):
        p = f"model.layers.{i}."
        for e, (w, m) in enumerate(zip(widths, mlps)):
            t |= {
                p + f"input_layernorms.{e}.weight": r(w),
                p + f"post_attention_layernorms.{e}.weight": r(w),
                p + f"self_attn.qkv_proj_experts.{e}.weight": r(qkv, w),
                p + f"self_attn.qkv_proj_experts.{e}.bias": r(qkv),
                p + f"self_attn.o_proj_experts.{e}.weight": r(w, d["text"]),
                p + f"moe.experts.{e}.gate_up_proj.weight": r(2 * m, w),
                p + f"moe.experts.{e}.down_proj.weight": r(w, m),
            }
    t |= {
        "model.norms.0.weight": r(d["text"]),
        "model.norms.1.weight": r(d["act"]),
        "action_preprocessor.w1.weight": r(d["act"], 52),
        "action_preprocessor.w2.weight": r(d["act"], 2 * d["act"]),
        "action_preprocessor.w3.weight": r(d["act"], d["act"]),
        "action_preprocessor.action_proj_back.weight": r(26, d["act"]),
    }
    return t


def release_model_config(d: dict = TINY_RELEASE) -> dict:
    """The Qwen2.5-VL-style model config of the release (transformers' nested text/vision sections)."""
    return {
        "model_type": "qwen2_5_vl",
        "image_token_id": 151655,
        "vision_start_token_id": 151652,
        "vision_end_token_id": 151653,
        "action_token_id": 151666,
        "tie_word_embeddings": True,
        "text_config": {
            "hidden_size": d["text"],
            "num_hidden_layers": d["layers"],
            "num_attention_heads": d["heads"],
            "num_key_value_heads": d["kv_heads"],
            "intermediate_size": d["vl_mlp"],
            "vocab_size": d["vocab"],
            "rms_norm_eps": 1e-6,
            "rope_theta": 1e6,
            "rope_scaling": {"type": "mrope", "mrope_section": [2, 1, 1]},
        },
        "vision_config": {
            "depth": d["depth"],
            "hidden_size": d["vit"],
            "intermediate_size": d["vit_mlp"],
            "num_heads": d["vit_heads"],
            "out_hidden_size": d["text"],
            "patch_size": d["patch"],
            "spatial_merge_size": d["merge"],
            "temporal_patch_size": d["temporal"],
            "window_size": 112,
            "fullatt_block_indexes": [1],
            "tokens_per_second": 2,
        },
        "dim_inputs": [d["text"], d["act"]],
        "experts": [
            {"hidden_size": d["text"], "intermediate_size": d["vl_mlp"]},
            {"hidden_size": d["act"], "intermediate_size": d["act_mlp"]},
        ],
        "action_hidden_size": d["act"],
        "noise_scheduler": {"beta_alpha": 1.5, "beta_beta": 1.0, "s": 0.999},
    }


# A token only the fixture folders' tokenizer has (after the two placeholders): it tells which tokenizer a builder uses.
FIXTURE_TOKEN, FIXTURE_TOKEN_ID = "<|wall_fixture|>", 151667
# The Qwen2.5-VL image processor settings the release's processor folder carries (written back verbatim).
PREPROCESSOR_CONFIG = {
    "image_processor_type": "Qwen2VLImageProcessor",
    "min_pixels": 3136,
    "max_pixels": 12845056,
    "patch_size": 14,
    "temporal_patch_size": 2,
    "merge_size": 2,
}


def write_release_tokenizer(directory, placeholders: bool = True, marker: bool = True) -> None:
    """The release's tokenizer files: Qwen2.5-VL's (the offline default trimmed to it), with
    ``<|propri|>`` / ``<|action|>`` appended as the release's processor does (``placeholders``; an
    original snapshot may lack them), then ``FIXTURE_TOKEN`` so a test can tell this tokenizer apart."""
    import json
    from pathlib import Path

    from policy.text_tokenizer import ACTION_TOKEN, PROPRIO_TOKEN, qwen2_5_vl_default

    tokenizer = qwen2_5_vl_default()
    if placeholders:
        tokenizer.add_special_tokens({"additional_special_tokens": [PROPRIO_TOKEN, ACTION_TOKEN]})
    if marker:
        if not placeholders:
            raise ValueError("the marker token sits after the placeholders")
        tokenizer.add_special_tokens(
            {"additional_special_tokens": [FIXTURE_TOKEN]}, replace_additional_special_tokens=False
        )
        assert tokenizer.convert_tokens_to_ids(FIXTURE_TOKEN) == FIXTURE_TOKEN_ID
    tokenizer.save_pretrained(str(directory))
    (Path(directory) / "preprocessor_config.json").write_text(json.dumps(PREPROCESSOR_CONFIG))


def write_release(
    directory, layout: str, tensors: dict[str, torch.Tensor], shards: int = 1, tokenizer: bool = False
) -> None:
    """A released folder: weights (optionally sharded + index), config.json, LeRobot processor files,
    and with ``tokenizer`` the Qwen2.5-VL processor files (``write_release_tokenizer``)."""
    import json
    from pathlib import Path

    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if layout == "native":
        state = {"model." + k: v for k, v in tensors.items()}
        config = {
            "type": "wall_oss_05",
            "chunk_size": 32,
            "n_action_steps": 32,
            "max_action_dim": 26,
            "max_state_dim": 26,
            "num_inference_timesteps": 10,
            "vlm_config": release_model_config(),
        }
    else:  # the author snapshot also keeps the tied head and per-robot normaliser tensors
        state = dict(
            tensors,
            **{
                "lm_head.weight": tensors["model.embed_tokens.weight"].clone(),
                "action_preprocessor.normalizer_action.min.robot_a": torch.zeros(26),
            },
        )
        config = release_model_config()
    keys = sorted(state)
    if shards == 1:
        save_file({k: state[k].contiguous() for k in keys}, str(directory / "model.safetensors"))
    else:
        weight_map = {}
        for s in range(shards):
            name = f"model-{s + 1:05d}-of-{shards:05d}.safetensors"
            part = keys[s::shards]
            save_file({k: state[k].contiguous() for k in part}, str(directory / name))
            weight_map |= {k: name for k in part}
        (directory / "model.safetensors.index.json").write_text(json.dumps({"metadata": {}, "weight_map": weight_map}))
    (directory / "config.json").write_text(json.dumps(config))
    stats = {
        "observation.state.q01": -torch.arange(26.0) - 1,
        "observation.state.q99": torch.arange(26.0) + 1,
        "action.q01": -2 * torch.ones(26),
        "action.q99": 3 * torch.ones(26),
    }
    state_file = "policy_preprocessor_step_5_normalizer_processor.safetensors"
    save_file(stats, str(directory / state_file))
    steps = [
        {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
        {
            "registry_name": "normalizer_processor",
            "state_file": state_file,
            "config": {"eps": 1.0, "norm_map": {"VISUAL": "IDENTITY", "STATE": "QUANTILES", "ACTION": "QUANTILES"}},
        },
    ]
    (directory / "policy_preprocessor.json").write_text(json.dumps({"name": "policy_preprocessor", "steps": steps}))
    if tokenizer:
        write_release_tokenizer(directory)
