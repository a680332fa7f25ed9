"""The VL expert's vision tower: transformers' Qwen2.5-VL ViT, built from our VisionConfig."""

from __future__ import annotations

from transformers.models.qwen2_5_vl.configuration_qwen2_5_vl import Qwen2_5_VLVisionConfig
from transformers.models.qwen2_5_vl.modeling_qwen2_5_vl import Qwen2_5_VisionTransformerPretrainedModel

from policy.config import VisionConfig


def hf_vision_config(vision: VisionConfig) -> Qwen2_5_VLVisionConfig:
    cfg = Qwen2_5_VLVisionConfig(
        depth=vision.depth,
        hidden_size=vision.hidden_size,
        intermediate_size=vision.intermediate_size,
        num_heads=vision.num_heads,
        in_channels=vision.in_channels,
        patch_size=vision.patch_size,
        spatial_merge_size=vision.spatial_merge_size,
        temporal_patch_size=vision.temporal_patch_size,
        tokens_per_second=vision.tokens_per_second,
        window_size=vision.window_size,
        out_hidden_size=vision.out_hidden_size,
        fullatt_block_indexes=list(vision.fullatt_block_indexes),
    )
    cfg._attn_implementation = "sdpa"
    return cfg


def build_vision_tower(vision: VisionConfig) -> Qwen2_5_VisionTransformerPretrainedModel:
    """pixel_values (N, patch_dim), grid_thw (I, 3) -> merged tokens (N / merge^2, out_hidden)."""
    return Qwen2_5_VisionTransformerPretrainedModel(hf_vision_config(vision))
