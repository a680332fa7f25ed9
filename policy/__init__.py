"""policy: the Wall-OSS-0.5 model, its sequence builder and training helpers."""

from policy.batch import IGNORE_INDEX, Batch, TokenType
from policy.config import (
    ActionExpertConfig,
    FlowConfig,
    LossConfig,
    SequenceConfig,
    TextConfig,
    VisionConfig,
    WallOSSConfig,
)
from policy.errors import PolicyError
from policy.inference import InferenceConfig, Policy, load_policy
from policy.model import LoadReport, WallOSS
from policy.params import optimizer_params, param_counts, param_groups
from policy.sequence import Sample, SequenceBuilder
from policy.text_tokenizer import load_text_tokenizer
from policy.tokenizer import (
    ActionTokenizer,
    FASTTokenizer,
    RVQActionTokenizer,
    RVQConfig,
    load_action_tokenizer,
    make_action_tokenizer,
    reconstruction_error_by_depth,
    train_rvq,
)

__all__ = [
    "InferenceConfig",
    "Policy",
    "load_policy",
    "ActionTokenizer",
    "FASTTokenizer",
    "RVQActionTokenizer",
    "RVQConfig",
    "load_action_tokenizer",
    "make_action_tokenizer",
    "reconstruction_error_by_depth",
    "train_rvq",
    "IGNORE_INDEX",
    "ActionExpertConfig",
    "Batch",
    "FlowConfig",
    "LoadReport",
    "LossConfig",
    "PolicyError",
    "Sample",
    "SequenceBuilder",
    "SequenceConfig",
    "TextConfig",
    "TokenType",
    "VisionConfig",
    "WallOSS",
    "WallOSSConfig",
    "load_text_tokenizer",
    "optimizer_params",
    "param_counts",
    "param_groups",
]
