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
from policy.model import LoadReport, WallOSS
from policy.params import make_optimizers, param_counts, param_groups
from policy.sequence import Sample, SequenceBuilder
from policy.text_tokenizer import load_text_tokenizer

__all__ = [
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
    "make_optimizers",
    "param_counts",
    "param_groups",
]
