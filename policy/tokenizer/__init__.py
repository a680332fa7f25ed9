"""Action tokenizers: the Vision-Aligned RVQ tokenizer (report §2.1.2) and the FAST baseline."""

from policy.tokenizer.base import ACTION_DIM, PAD, ActionTokenizer
from policy.tokenizer.dct import dct, dct_matrix, idct, torch_dct, torch_idct
from policy.tokenizer.fast import FASTTokenizer
from policy.tokenizer.metrics import reconstruction_error, reconstruction_error_by_depth
from policy.tokenizer.registry import load_action_tokenizer, make_action_tokenizer
from policy.tokenizer.rvq import ResidualVQ
from policy.tokenizer.synthetic import smooth_chunks
from policy.tokenizer.training import train_rvq
from policy.tokenizer.vision_aligned import RVQ_PRESETS, RVQActionTokenizer, RVQConfig, make_config

__all__ = [
    "ACTION_DIM",
    "PAD",
    "RVQ_PRESETS",
    "ActionTokenizer",
    "FASTTokenizer",
    "RVQActionTokenizer",
    "RVQConfig",
    "ResidualVQ",
    "dct",
    "dct_matrix",
    "idct",
    "load_action_tokenizer",
    "make_action_tokenizer",
    "make_config",
    "reconstruction_error",
    "reconstruction_error_by_depth",
    "smooth_chunks",
    "torch_dct",
    "torch_idct",
    "train_rvq",
]
