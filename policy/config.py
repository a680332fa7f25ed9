"""Frozen configuration of the Wall-OSS-0.5 model and its named presets.

A config is plain data: it round-trips through JSON (``to_dict``/``from_dict``) so a checkpoint
directory holds ``config.json`` + ``model.safetensors`` and nothing executable.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

from policy.errors import PolicyError


@dataclass(frozen=True)
class VisionConfig:
    """Qwen2.5-VL vision tower (a ViT with 2x2 patch merging and windowed attention)."""

    depth: int = 32
    hidden_size: int = 1280
    intermediate_size: int = 3420
    num_heads: int = 16
    patch_size: int = 14
    spatial_merge_size: int = 2
    temporal_patch_size: int = 2
    window_size: int = 112
    fullatt_block_indexes: tuple[int, ...] = (7, 15, 23, 31)
    out_hidden_size: int = 2048  # = text hidden size: merged patches become text-width tokens
    tokens_per_second: int = 2
    in_channels: int = 3

    @property
    def patch_dim(self) -> int:
        """Length of one flattened patch row in ``pixel_values``."""
        return self.in_channels * self.temporal_patch_size * self.patch_size**2


@dataclass(frozen=True)
class TextConfig:
    """The VL expert: Qwen2.5-VL's text decoder."""

    hidden_size: int = 2048
    num_layers: int = 36
    num_heads: int = 16
    num_kv_heads: int = 2
    intermediate_size: int = 11008
    vocab_size: int = 151936
    rms_norm_eps: float = 1e-6
    rope_theta: float = 1_000_000.0
    mrope_section: tuple[int, int, int] = (16, 24, 24)  # (t, h, w) halves of the head dim
    tie_word_embeddings: bool = True

    @property
    def head_dim(self) -> int:
        return self.hidden_size // self.num_heads


@dataclass(frozen=True)
class ActionExpertConfig:
    """The Action expert: one extra transformer block per layer for the noisy action tokens.

    It shares heads and head dim with the VL expert (joint attention needs equal q/k/v head dims)
    but has its own width and MLP size. Flow time enters once, at the input (no adaRMS): a
    sinusoidal embedding mixed into each action token by the action head.
    """

    hidden_size: int = 1024
    intermediate_size: int = 2048
    action_dim: int = 26
    horizon: int = 32  # 1 s of frames at the data's fps


@dataclass(frozen=True)
class FlowConfig:
    """Flow matching: path A^t = t A + (1-t) eps, t = s (1-u), u ~ Beta(alpha, beta)."""

    beta_alpha: float = 1.5
    beta_beta: float = 1.0
    time_scale: float = 0.999  # s: training t <= s, and sampling integrates t from 0 to s
    loss: str = "action"  # "action" (Action-Space Supervision) or "velocity" (plain FM)
    num_steps: int = 10

    LOSSES: ClassVar[tuple[str, ...]] = ("action", "velocity")


@dataclass(frozen=True)
class LossConfig:
    """L = flow_weight L_flow + act_ce_weight L_act-CE + mm_ce_weight L_mm-CE."""

    flow_weight: float = 1.0
    act_ce_weight: float = 0.01
    mm_ce_weight: float = 0.01
    stop_gradient: bool = False  # ablation: flow loss does not reach the VL expert
    flow_only: bool = False  # ablation: no action-token cross-entropy


@dataclass(frozen=True)
class SequenceConfig:
    """How the sequence builder turns an observation into tokens."""

    image_longest_side: int = 448
    min_pixels: int = 56 * 56
    max_pixels: int = 28 * 28 * 1280
    proprio_bins: int = 256  # state in [-1, 1] -> integers 0..bins-1 written as text
    proprio_dropout: float = 0.1  # train-time probability of dropping the whole state string
    proprio_noise_std: float = 0.02  # train-time Gaussian perturbation before discretising
    embodiment_prompt: str = "You are a bimanual robot."


@dataclass(frozen=True)
class SpecialTokens:
    """Qwen chat-template ids (identical in the Qwen2.5-VL and the offline Qwen3 vocabularies)."""

    im_start: int = 151644
    im_end: int = 151645
    vision_start: int = 151652
    vision_end: int = 151653
    image_pad: int = 151655
    pad: int = 151643  # <|endoftext|>
    # Placeholders the release adds to the Qwen2.5-VL tokenizer (ids after its 151665 tokens). The
    # proprio one is replaced by the state integers and the action one by flow tokens, so neither id
    # reaches the embedding; they are kept for the released config (action_token_id).
    proprio_placeholder: int = 151665  # <|propri|>
    action_placeholder: int = 151666  # <|action|>


@dataclass(frozen=True)
class WallOSSConfig:
    """Everything needed to build a WallOSS model."""

    name: str = "wall-oss-0.5"
    vision: VisionConfig = field(default_factory=VisionConfig)
    text: TextConfig = field(default_factory=TextConfig)
    action: ActionExpertConfig = field(default_factory=ActionExpertConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    tokens: SpecialTokens = field(default_factory=SpecialTokens)
    # Discrete action codes, appended after the text vocabulary; 0 = none (the release as published:
    # its embedding has only the Qwen rows). A fine-tune with an action tokenizer appends them.
    action_vocab_size: int = 0
    num_action_tokens: int = 0  # max discrete action tokens per chunk

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def action_token_offset(self) -> int:
        """Vocabulary id of action code 0 (codes live in appended embedding / LM-head rows)."""
        return self.text.vocab_size

    @property
    def total_vocab_size(self) -> int:
        return self.text.vocab_size + self.action_vocab_size

    @classmethod
    def preset(cls, name: str) -> WallOSSConfig:
        if name not in PRESETS:
            raise PolicyError(f"unknown preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
        return PRESETS[name]

    @classmethod
    def presets(cls) -> tuple[str, ...]:
        return tuple(sorted(PRESETS))

    def replace(self, **changes: Any) -> WallOSSConfig:
        return dataclasses.replace(self, **changes)

    def with_fps(self, fps: float, seconds: float = 1.0) -> WallOSSConfig:
        """Set the action horizon to ``seconds`` of frames at the data's control rate."""
        if fps <= 0:
            raise PolicyError(f"fps must be positive, got {fps}")
        return self.replace(action=dataclasses.replace(self.action, horizon=max(1, round(fps * seconds))))

    def with_action_tokenizer(self, tokenizer: Any) -> WallOSSConfig:
        """Size the discrete-action vocabulary from an action tokenizer (``vocab_size``, ``num_tokens``)."""
        return self.replace(action_vocab_size=int(tokenizer.vocab_size), num_action_tokens=int(tokenizer.num_tokens))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WallOSSConfig:
        sections = {f.name: f.type for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in sections:
                raise PolicyError(f"unknown config key {key!r}; keys: {', '.join(sections)}")
            sub = _SECTION_TYPES.get(key)
            kwargs[key] = _build_section(sub, key, value) if sub is not None else value
        return cls(**kwargs)


_SECTION_TYPES: dict[str, type] = {
    "vision": VisionConfig,
    "text": TextConfig,
    "action": ActionExpertConfig,
    "flow": FlowConfig,
    "loss": LossConfig,
    "sequence": SequenceConfig,
    "tokens": SpecialTokens,
}


def _build_section(kind: type, key: str, value: dict[str, Any]) -> Any:
    names = {f.name for f in dataclasses.fields(kind)}
    unknown = set(value) - names
    if unknown:
        raise PolicyError(f"unknown keys {sorted(unknown)} in config section {key!r}; keys: {', '.join(sorted(names))}")
    # JSON turns tuples into lists; frozen configs keep tuples so they stay hashable.
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})


def _validate(config: WallOSSConfig) -> None:
    text, vision = config.text, config.vision
    if text.hidden_size % text.num_heads or text.num_heads % text.num_kv_heads:
        raise PolicyError(
            f"text hidden {text.hidden_size} must divide into {text.num_heads} heads, "
            f"and heads into {text.num_kv_heads} KV heads"
        )
    if 2 * sum(text.mrope_section) != text.head_dim:
        raise PolicyError(f"mrope_section {text.mrope_section} must sum to head_dim/2 = {text.head_dim // 2}")
    if vision.out_hidden_size != text.hidden_size:
        raise PolicyError(f"vision out_hidden_size {vision.out_hidden_size} must equal text hidden {text.hidden_size}")
    if vision.hidden_size % vision.num_heads:
        raise PolicyError(f"vision hidden {vision.hidden_size} must divide into {vision.num_heads} heads")
    if config.flow.loss not in FlowConfig.LOSSES:
        raise PolicyError(f"unknown flow loss {config.flow.loss!r}; choices: {', '.join(FlowConfig.LOSSES)}")
    if config.action.hidden_size % 2:
        raise PolicyError(f"action hidden {config.action.hidden_size} must be even (sin/cos time embedding)")
    if not 0 < config.flow.time_scale <= 1:
        raise PolicyError(f"flow time_scale must be in (0, 1], got {config.flow.time_scale}")
    if config.action.horizon < 1 or config.action.action_dim < 1:
        raise PolicyError("action horizon and action_dim must be positive")
    if config.action_vocab_size < 0 or config.num_action_tokens < 0:
        raise PolicyError("action_vocab_size and num_action_tokens must be >= 0")
    if (config.action_vocab_size == 0) != (config.num_action_tokens == 0):
        raise PolicyError("action_vocab_size and num_action_tokens are both 0 (no discrete branch) or both positive")


PRESETS: dict[str, WallOSSConfig] = {}


def register_preset(config: WallOSSConfig) -> WallOSSConfig:
    if config.name in PRESETS:
        raise PolicyError(f"preset {config.name!r} already registered")
    PRESETS[config.name] = config
    return config


# The released Wall-OSS-0.5 (LeRobot's wall_oss_05): Qwen2.5-VL-3B-Instruct as the VL expert
# (width 2048, MLP 11008) and a full-depth Action expert of width 1024, MLP 2048; 26-D actions,
# 32-step chunks, 10 Euler steps to s = 0.999, state written as 512-bin integers.
register_preset(WallOSSConfig(name="wall-oss-0.5", sequence=SequenceConfig(proprio_bins=512)))

# Tiny model for CPU tests: real Qwen vocabulary (so the real tokenizer works), hidden 128.
register_preset(
    WallOSSConfig(
        name="debug",
        vision=VisionConfig(
            depth=2, hidden_size=64, intermediate_size=128, num_heads=2, fullatt_block_indexes=(1,), out_hidden_size=128
        ),
        text=TextConfig(
            hidden_size=128, num_layers=2, num_heads=4, num_kv_heads=2, intermediate_size=256, mrope_section=(4, 6, 6)
        ),
        action=ActionExpertConfig(hidden_size=64, intermediate_size=128, horizon=32),  # half the VL width, as released
        sequence=SequenceConfig(image_longest_side=56),
        action_vocab_size=64,
        num_action_tokens=8,
    )
)

# The released structure sized for training from scratch on a 2-core CPU, chosen by measurement
# (benchmarks/learn_loop.py, switch_pressing, 50 demos, 20 held-out layouts): 2 decoder layers of
# width 128 (Action expert 64), a 2-block vision tower on 56 px views (4 tokens each), ~0.35 s per
# batch-16 step on one core, reached 67% held-out progress after 2,500 steps; a 3-layer variant 59%
# after 3,200 and a 4-layer 256-wide one costs 6.5x per step. The vocabulary stays Qwen's: its
# embedding is frozen by the from-scratch recipe, and the action-token CE never touches its rows.
CPU = WallOSSConfig(
    name="cpu",
    vision=VisionConfig(
        depth=2, hidden_size=64, intermediate_size=128, num_heads=2, fullatt_block_indexes=(1,), out_hidden_size=128
    ),
    text=TextConfig(
        hidden_size=128, num_layers=2, num_heads=4, num_kv_heads=2, intermediate_size=256, mrope_section=(4, 6, 6)
    ),
    action=ActionExpertConfig(hidden_size=64, intermediate_size=128, horizon=32),
    sequence=SequenceConfig(image_longest_side=56),
)
register_preset(CPU)

# The same model on 84 px views (9 tokens each; record at 112 px). Halfway through two pot_lid_covering
# learn loops run side by side it led (32% after 1,600 of 3,200 steps, 112 px views 25.5% after 1,300
# of 2,600, the 56 px preset 11.5-19% at the same share of its schedules), and its full 3,600-step run
# scored 43.0% / 40.5% on two sets of 20 held-out layouts, where the 56 px preset's 4,400-step run
# scored 39.0% / 52.0%: not better at the end, within the layouts' spread. A step costs ~1.2x.
register_preset(CPU.replace(name="cpu84", sequence=SequenceConfig(image_longest_side=84)))
