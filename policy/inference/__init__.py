"""Inference: checkpoint -> Policy (transforms + sampling), with optional CUDA graphs and fused kernels."""

from policy.inference.checkpoint_files import CheckpointFiles, read_norm_stats, resolve_checkpoint
from policy.inference.cuda_graph import GraphedSampler, cuda_graphs_available
from policy.inference.fused import fuse_model, fused_available, unfuse_model
from policy.inference.policy import InferenceConfig, Policy, load_policy

__all__ = [
    "CheckpointFiles",
    "GraphedSampler",
    "InferenceConfig",
    "Policy",
    "cuda_graphs_available",
    "fuse_model",
    "fused_available",
    "load_policy",
    "read_norm_stats",
    "resolve_checkpoint",
    "unfuse_model",
]
