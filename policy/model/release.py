"""The released Wall-OSS-0.5 checkpoint, read and written by value in both layouts it circulates in.

- ``original``: the author snapshot; the author model is the root (``model.*`` decoder,
  ``visual.*`` ViT, ``action_preprocessor.*`` action head, a tied ``lm_head.weight``), and
  ``config.json`` is the Qwen2.5-VL-style model config (``dim_inputs``, ``experts``, ...).
- ``native``: LeRobot's ``wall_oss_05`` policy folder; the policy is the root, so every key has one
  more ``model.`` prefix and no ``lm_head``; ``config.json`` holds the model config as ``vlm_config``;
  ``policy_preprocessor.json`` names the normaliser state (``action.q01``, ``observation.state.q99``, ...).

Both carry the Qwen2.5-VL processor files (``tokenizer.json``, ``tokenizer_config.json``, ...,
``preprocessor_config.json``), the tokenizer with ``<|propri|>`` / ``<|action|>`` appended. When present
the model keeps that tokenizer (``model.text_tokenizer``, which ``SequenceBuilder.for_model`` uses) and
saving writes it back; without them the offline default (with the placeholders) stands in.

The release fuses what we keep split (Qwen2.5-VL's names, so the HF equivalence and Muon's
per-matrix updates stay as they are): per expert one ``qkv_proj`` = [q; k; v] and one
``gate_up_proj`` = [gate; up], and ``gate_up_proj`` in every ViT block. Loading splits those rows,
saving concatenates them back; every other tensor maps one to one.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from policy.config import ActionExpertConfig, TextConfig, VisionConfig, WallOSSConfig
from policy.data.normalize import NormStats
from policy.errors import PolicyError
from policy.model.rope import MRoPE
from policy.text_tokenizer import check_special_tokens, has_tokenizer_files, load_text_tokenizer, save_text_tokenizer

ORIGINAL, NATIVE = "original", "native"
LAYOUTS = (ORIGINAL, NATIVE)
CONFIG_FILE, WEIGHTS_FILE, INDEX_SUFFIX = "config.json", "model.safetensors", ".safetensors.index.json"
PRE_FILE, POST_FILE = "policy_preprocessor.json", "policy_postprocessor.json"
# The Qwen2.5-VL processor's non-tokenizer files: kept verbatim so a saved folder stays loadable by
# ``Qwen2_5_VLProcessor.from_pretrained`` (what LeRobot's wall_oss_05 reads) as the release was.
PROCESSOR_FILES = (
    "preprocessor_config.json",
    "video_preprocessor_config.json",
    "processor_config.json",
    "chat_template.json",
)
NORMALIZER, UNNORMALIZER = "normalizer_processor", "unnormalizer_processor"
STATE_FEATURE, ACTION_FEATURE = "observation.state", "action"
_EMBED = "model.embed_tokens.weight"  # release key (original layout) of the token embedding
_OUR_EMBED = "model.language_model.embed_tokens.weight"

# Our parameter name -> (release name, position in the fused tensor). Checked in order.
_RULES: list[tuple[re.Pattern, str, dict[str, int] | None]] = [
    (
        re.compile(r"model\.visual\.blocks\.(\d+)\.mlp\.(gate|up)_proj\.(weight|bias)"),
        r"visual.blocks.\1.mlp.gate_up_proj.\3",
        {"gate": 0, "up": 1},
    ),
    (re.compile(r"model\.visual\.(.+)"), r"visual.\1", None),
    (re.compile(r"model\.language_model\.embed_tokens\.weight"), _EMBED, None),
    (re.compile(r"model\.language_model\.norm\.weight"), "model.norms.0.weight", None),
    (re.compile(r"model\.language_model\.action_norm\.weight"), "model.norms.1.weight", None),
    (re.compile(r"action_head\.(w1|w2|w3|action_proj_back)\.weight"), r"action_preprocessor.\1.weight", None),
]
_LAYER = re.compile(r"model\.language_model\.layers\.(\d+)\.(action_expert\.)?(.+)")
_LAYER_RULES: list[tuple[re.Pattern, str, dict[str, int] | None]] = [
    (re.compile(r"(input_layernorm|post_attention_layernorm)\.weight"), r"\1s.{e}.weight", None),
    (
        re.compile(r"self_attn\.(q|k|v)_proj\.(weight|bias)"),
        r"self_attn.qkv_proj_experts.{e}.\2",
        {"q": 0, "k": 1, "v": 2},
    ),
    (re.compile(r"self_attn\.o_proj\.weight"), r"self_attn.o_proj_experts.{e}.weight", None),
    (re.compile(r"mlp\.(gate|up)_proj\.weight"), r"moe.experts.{e}.gate_up_proj.weight", {"gate": 0, "up": 1}),
    (re.compile(r"mlp\.down_proj\.weight"), r"moe.experts.{e}.down_proj.weight", None),
]


def release_name(ours: str) -> tuple[str, int]:
    """Our state-dict key -> (original-layout key, its row block in that tensor)."""
    m = _LAYER.fullmatch(ours)
    if m:
        layer, expert, rest = m.group(1), 1 if m.group(2) else 0, m.group(3)
        for pattern, template, order in _LAYER_RULES:
            r = pattern.fullmatch(rest)
            if r:
                name = f"model.layers.{layer}." + r.expand(template).replace("{e}", str(expert))
                return name, order[r.group(1)] if order else 0
    for pattern, template, order in _RULES:
        r = pattern.fullmatch(ours)
        if r:
            return r.expand(template), order[r.group(2)] if order else 0
    raise PolicyError(f"parameter {ours} has no place in the released layout")


def release_groups(model: nn.Module) -> dict[str, list[str]]:
    """Original-layout key -> our keys whose rows it concatenates (in order). The tied LM head is left out."""
    parts: dict[str, list[tuple[int, str]]] = {}
    for name, _ in model.named_parameters():  # de-duplicated: the tied lm_head is the embedding
        key, position = release_name(name)
        parts.setdefault(key, []).append((position, name))
    return {key: [n for _, n in sorted(v)] for key, v in parts.items()}


def with_layout(key: str, layout: str) -> str:
    return "model." + key if layout == NATIVE else key


def is_normaliser_key(key: str) -> bool:
    """Per-robot normaliser tensors old snapshots keep in the weights; the release reads its
    statistics from the processor files instead, and so do we."""
    return any(part.startswith("normalizer_") for part in key.split("."))


# -- files ------------------------------------------------------------------------------------------


def weight_files(path: Path) -> dict[str, Path]:
    """Every tensor key -> the safetensors file holding it (one file, or the shards an index names)."""
    indexes = sorted(path.glob("*" + INDEX_SUFFIX))
    if indexes:
        weight_map = json.loads(indexes[0].read_text()).get("weight_map", {})
        return {k: path / f for k, f in weight_map.items()}
    files = [path / WEIGHTS_FILE] if (path / WEIGHTS_FILE).is_file() else sorted(path.glob("*.safetensors"))
    files = [f for f in files if not f.name.startswith("policy_")]  # processor state files
    if not files:
        raise PolicyError(f"no {WEIGHTS_FILE} (or *{INDEX_SUFFIX}) in {path}")
    out: dict[str, Path] = {}
    for file in files:
        with safe_open(str(file), framework="pt") as f:
            out.update({k: file for k in f.keys()})
    return out


def _shapes(files: Mapping[str, Path]) -> dict[str, tuple[int, ...]]:
    """Tensor shapes from the safetensors headers (nothing is loaded)."""
    shapes: dict[str, tuple[int, ...]] = {}
    for file in sorted(set(files.values())):
        with safe_open(str(file), framework="pt") as f:
            for k in f.keys():
                if k in files and files[k] == file:
                    shapes[k] = tuple(f.get_slice(k).get_shape())
    return shapes


def detect_layout(keys) -> str:
    keys = set(keys)
    if "model." + _EMBED in keys:
        return NATIVE
    if _EMBED in keys:
        return ORIGINAL
    raise PolicyError(f"not a Wall-OSS-0.5 checkpoint: neither {_EMBED} nor model.{_EMBED} is in its weights")


def is_release_dir(path: str | Path) -> bool:
    """A released-layout folder: its config is the model config (``dim_inputs``) or a LeRobot one (``vlm_config``)."""
    meta = Path(path) / CONFIG_FILE
    if not meta.is_file():
        return False
    payload = json.loads(meta.read_text())
    return "vlm_config" in payload or "dim_inputs" in payload


def read_release_json(path: Path) -> dict[str, Any]:
    file = path / CONFIG_FILE
    if not file.is_file():
        raise PolicyError(f"{path} has no {CONFIG_FILE}: not a Wall-OSS-0.5 checkpoint folder")
    return json.loads(file.read_text())


# -- config -----------------------------------------------------------------------------------------


def _get(section: Mapping, top: Mapping, key: str, default: Any = None) -> Any:
    return section.get(key, top.get(key, default))


def config_from_release(path: str | Path, base: WallOSSConfig | None = None) -> WallOSSConfig:
    """Sizes from ``config.json``, vocabulary rows and MLP sizes from the weights' shapes.

    The rest (action vocabulary for discrete codes, loss and sequence settings) comes from ``base``,
    or the ``wall-oss-0.5`` preset.
    """
    path = Path(path)
    payload = read_release_json(path)
    vlm = payload.get("vlm_config") or payload
    text_cfg, vision_cfg = vlm.get("text_config") or {}, vlm.get("vision_config") or {}
    shapes = _shapes(weight_files(path))
    layout = detect_layout(shapes)
    widths = [int(w) for w in vlm.get("dim_inputs") or ()]
    if len(widths) != 2:
        raise PolicyError(f"{path}/{CONFIG_FILE}: expected dim_inputs [VL width, Action width], got {widths}")

    def mlp(expert: int) -> int:  # the weights are the authority; gate_up holds 2 x MLP rows
        key = with_layout(f"model.layers.0.moe.experts.{expert}.gate_up_proj.weight", layout)
        if key not in shapes:
            raise PolicyError(f"{path}: weights lack {key}")
        return shapes[key][0] // 2

    rope = _get(text_cfg, vlm, "rope_scaling") or _get(text_cfg, vlm, "rope_parameters") or {}
    rows, width = shapes[with_layout(_EMBED, layout)]
    if width != widths[0]:
        raise PolicyError(f"{path}: embedding width {width} differs from dim_inputs[0] = {widths[0]}")
    text = TextConfig(
        hidden_size=widths[0],
        num_layers=int(_get(text_cfg, vlm, "num_hidden_layers")),
        num_heads=int(_get(text_cfg, vlm, "num_attention_heads")),
        num_kv_heads=int(_get(text_cfg, vlm, "num_key_value_heads")),
        intermediate_size=mlp(0),
        vocab_size=rows,
        rms_norm_eps=float(_get(text_cfg, vlm, "rms_norm_eps", 1e-6)),
        rope_theta=float(_get(text_cfg, vlm, "rope_theta", TextConfig.rope_theta)),
        mrope_section=tuple(rope.get("mrope_section", TextConfig.mrope_section)),
        tie_word_embeddings=True,  # the release always ties the LM head to the embedding
    )
    d = VisionConfig()
    vision = VisionConfig(
        **{
            f.name: (
                tuple(vision_cfg[f.name])
                if isinstance(vision_cfg.get(f.name), list)
                else vision_cfg.get(f.name, getattr(d, f.name))
            )
            for f in dataclasses.fields(VisionConfig)
        }
    )
    if "in_chans" in vision_cfg:
        vision = dataclasses.replace(vision, in_channels=int(vision_cfg["in_chans"]))
    # A run's own config sets the horizon (its data's rate); alone, the release's chunk size does.
    horizon = base.action.horizon if base is not None else int(payload.get("chunk_size", ActionExpertConfig.horizon))
    base = WallOSSConfig.preset("wall-oss-0.5") if base is None else base
    action = ActionExpertConfig(
        hidden_size=widths[1], intermediate_size=mlp(1), action_dim=base.action.action_dim, horizon=horizon
    )
    scheduler = vlm.get("noise_scheduler") or {}
    flow = dataclasses.replace(
        base.flow,
        beta_alpha=float(scheduler.get("beta_alpha", base.flow.beta_alpha)),
        beta_beta=float(scheduler.get("beta_beta", base.flow.beta_beta)),
        time_scale=float(scheduler.get("s", base.flow.time_scale)),
        num_steps=int(
            payload.get("num_inference_timesteps", scheduler.get("num_inference_timesteps", base.flow.num_steps))
        ),
    )
    tokens = dataclasses.replace(
        base.tokens,
        image_pad=int(vlm.get("image_token_id", base.tokens.image_pad)),
        vision_start=int(vlm.get("vision_start_token_id", base.tokens.vision_start)),
        vision_end=int(vlm.get("vision_end_token_id", base.tokens.vision_end)),
        action_placeholder=int(vlm.get("action_token_id", base.tokens.action_placeholder)),
    )
    return base.replace(
        name=f"{base.name}@{path.name}", vision=vision, text=text, action=action, flow=flow, tokens=tokens
    )


def vlm_config(config: WallOSSConfig, source: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The release's model config for ``config``; fields of ``source`` we do not model are kept."""
    t, v, a = config.text, config.vision, config.action
    rope = {"type": "mrope", "mrope_section": list(t.mrope_section)}
    text = {
        "model_type": "qwen2_5_vl_text",
        "hidden_size": t.hidden_size,
        "num_hidden_layers": t.num_layers,
        "num_attention_heads": t.num_heads,
        "num_key_value_heads": t.num_kv_heads,
        "intermediate_size": t.intermediate_size,
        "vocab_size": config.total_vocab_size,
        "rms_norm_eps": t.rms_norm_eps,
        "rope_theta": t.rope_theta,
        "rope_scaling": rope,
        "hidden_act": "silu",
        "tie_word_embeddings": True,
        "pad_token_id": config.tokens.pad,
        "eos_token_id": config.tokens.im_end,
    }
    vision = {f.name: (list(x) if isinstance(x := getattr(v, f.name), tuple) else x) for f in dataclasses.fields(v)}
    out = dict(source or {})
    out.update(
        {
            "model_type": "qwen2_5_vl",
            "text_config": {**(out.get("text_config") or {}), **text},
            "vision_config": {**(out.get("vision_config") or {}), **vision, "model_type": "qwen2_5_vl"},
            "rope_scaling": rope,
            "tie_word_embeddings": True,
            "dim_inputs": [t.hidden_size, a.hidden_size],
            "experts": [
                {"hidden_size": t.hidden_size, "intermediate_size": t.intermediate_size, "hidden_act": "silu"},
                {"hidden_size": a.hidden_size, "intermediate_size": a.intermediate_size, "hidden_act": "silu"},
            ],
            "action_hidden_size": a.hidden_size,
            "noise_scheduler": {
                **(out.get("noise_scheduler") or {}),
                "beta_alpha": config.flow.beta_alpha,
                "beta_beta": config.flow.beta_beta,
                "s": config.flow.time_scale,
            },
            "image_token_id": config.tokens.image_pad,
            "vision_start_token_id": config.tokens.vision_start,
            "vision_end_token_id": config.tokens.vision_end,
            "action_token_id": config.tokens.action_placeholder,
        }
    )
    return out


# -- loading ----------------------------------------------------------------------------------------


@dataclass
class ReleaseLoadReport:
    layout: str
    loaded: list[str] = field(default_factory=list)  # checkpoint keys copied into the model
    ignored: list[str] = field(default_factory=list)  # the tied lm_head and in-weights normaliser tensors
    resized: list[str] = field(default_factory=list)  # embedding grown by appended action-code rows


def _check(
    groups: Mapping[str, list[str]],
    params: Mapping[str, torch.Tensor],
    shapes: Mapping[str, tuple],
    layout: str,
    config: WallOSSConfig,
    path: Path,
) -> tuple[list[str], list[str]]:
    """One error naming every missing, unexpected and mis-shaped tensor; -> (ignored, resized)."""
    missing, wrong, resized = [], [], []
    for key, ours in groups.items():
        name = with_layout(key, layout)
        if name not in shapes:
            missing.append(name)
            continue
        want = (sum(params[n].shape[0] for n in ours), *params[ours[0]].shape[1:])
        got = shapes[name]
        if got == want:
            continue
        if key == _EMBED and got[1:] == want[1:] and got[0] == config.text.vocab_size < want[0]:
            resized.append(name)  # the run appends discrete action-code rows
        else:
            wrong.append(f"{name}: checkpoint {list(got)}, model {list(want)}")
    known = {with_layout(k, layout) for k in groups}
    ignored = [k for k in shapes if k not in known and (is_normaliser_key(k) or k == "lm_head.weight")]
    unexpected = sorted(set(shapes) - known - set(ignored))
    if missing or unexpected or wrong:
        parts = [
            f"{len(x)} {label}: {', '.join(x[:12])}{' ...' if len(x) > 12 else ''}"
            for label, x in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", wrong))
            if x
        ]
        raise PolicyError(f"{path} ({layout} layout) does not fit the model: " + "; ".join(parts))
    return ignored, resized


def _set(model: nn.Module, name: str, tensor: torch.Tensor) -> None:
    owner, leaf = name.rsplit(".", 1)
    model.get_submodule(owner)._parameters[leaf] = nn.Parameter(tensor)


def _grow_rows(source: torch.Tensor, rows: int) -> torch.Tensor:
    """Append rows at the mean embedding plus small noise, so new codes start with ordinary logits."""
    mean, std = source.float().mean(0), source.float().std(0)
    new = mean + 0.1 * std * torch.randn(rows - source.shape[0], source.shape[1], device=source.device)
    return torch.cat([source, new.to(source.dtype)])


def _rebuild_buffers(model: nn.Module, device: torch.device) -> None:
    """The rotary tables are computed, not stored: recompute those the meta build left empty."""
    for module in model.modules():
        inv = module._buffers.get("inv_freq")
        if inv is None or not inv.is_meta:
            continue
        if isinstance(module, MRoPE):
            text = model.config.text
            fresh = MRoPE(text.head_dim, text.rope_theta, text.mrope_section).inv_freq
        else:  # the ViT's rotary table: 1 / 10000^(2i / dim)
            dim = 2 * inv.shape[0]
            fresh = 1.0 / 10000.0 ** (torch.arange(0, dim, 2, dtype=torch.float32) / dim)
        module._buffers["inv_freq"] = fresh.to(device)
    left = [n for n, t in [*model.named_parameters(), *model.named_buffers()] if t.is_meta]
    if left:
        raise PolicyError(f"tensors left unloaded: {left[:8]}")


def _tensors(files: Mapping[str, Path], device: str) -> Iterator[tuple[str, torch.Tensor]]:
    """One tensor at a time, file by file (a shard is never held whole)."""
    for file in sorted(set(files.values())):
        with safe_open(str(file), framework="pt", device=device) as f:
            for key in f.keys():
                if files.get(key) == file:
                    yield key, f.get_tensor(key)


@torch.no_grad()
def load_release(
    model: nn.Module,
    path: str | Path,
    device: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
) -> nn.Module:
    """Check every name and shape of a WallOSS ``model`` built on the meta device (from
    ``config_from_release(path, ...)``), then assign the release's tensors to it by value.

    ``dtype`` None keeps the stored dtypes. The report is at ``model.load_report`` and the
    source config at ``model.release_config`` (saving writes its extra fields back).
    """
    path, device, cfg = Path(path), torch.device(device), model.config
    tokenizer = release_tokenizer(path, cfg)  # before the weights: a mismatch fails fast
    files = weight_files(path)
    layout = detect_layout(files)
    params = dict(model.named_parameters())
    groups = release_groups(model)
    ignored, resized = _check(groups, params, _shapes(files), layout, cfg, path)
    by_name = {with_layout(k, layout): ours for k, ours in groups.items()}
    report = ReleaseLoadReport(layout, ignored=ignored, resized=resized)
    for key, tensor in _tensors(files, str(device)):
        ours = by_name.get(key)
        if ours is None:
            continue
        if dtype is not None and tensor.is_floating_point():
            tensor = tensor.to(dtype)
        if key in resized:
            tensor = _grow_rows(tensor, cfg.total_vocab_size)
        sizes = [params[n].shape[0] for n in ours]
        for name, part in zip(ours, tensor.split(sizes), strict=True):
            _set(model, name, part.clone() if len(ours) > 1 else part)  # clone: each split owns its rows
        report.loaded.append(key)
    model.lm_head.weight = model.decoder.embed_tokens.weight
    _rebuild_buffers(model, device)
    model.load_report = report
    model.release_config = read_release_json(path)
    model.release_processors = _processors(path)
    model.text_tokenizer = tokenizer
    model.release_files = {f: (path / f).read_text() for f in PROCESSOR_FILES if (path / f).is_file()}
    return model


def release_tokenizer(path: str | Path, config: WallOSSConfig):
    """The tokenizer a released folder carries, checked against ``config``'s ids; None when it has none."""
    path = Path(path)
    if not has_tokenizer_files(path):
        return None
    try:
        return load_text_tokenizer(path, config.tokens)
    except PolicyError as exc:
        raise PolicyError(
            f"{exc}; the model's ids come from {path / CONFIG_FILE} (action_token_id, "
            "image_token_id, vision_start/end_token_id) and the preset"
        ) from exc


# -- saving -----------------------------------------------------------------------------------------


def release_state_dict(model: nn.Module, layout: str = NATIVE) -> dict[str, torch.Tensor]:
    """Our parameters as the release's tensors (fused ones concatenated)."""
    if layout not in LAYOUTS:
        raise PolicyError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    params = dict(model.named_parameters())
    return {
        with_layout(key, layout): torch.cat([params[n].detach() for n in ours]).contiguous().cpu()
        for key, ours in release_groups(model).items()
    }


def save_release(
    model: nn.Module, directory: str | Path, stats: Mapping[str, NormStats] | None = None, layout: str = NATIVE
) -> Path:
    """Write ``model`` (and, given, the ``action`` / ``observation.state`` statistics) in a released layout.

    The native layout is what LeRobot's ``wall_oss_05`` loader reads; a model loaded from a
    release keeps that release's config fields and processor steps.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    save_file(release_state_dict(model, layout), str(directory / WEIGHTS_FILE), metadata={"format": "pt"})
    source = dict(getattr(model, "release_config", None) or {})
    vlm = vlm_config(model.config, source.get("vlm_config") if "vlm_config" in source else source or None)
    if layout == ORIGINAL:
        payload = vlm
    else:
        horizon = model.config.action.horizon
        payload = {
            "type": "wall_oss_05",
            "max_action_dim": 26,
            "max_state_dim": 26,
            **source,
            "vlm_config": vlm,
            "chunk_size": horizon,
            "n_action_steps": min(int(source.get("n_action_steps", horizon)), horizon),
            "num_inference_timesteps": model.config.flow.num_steps,
        }
    (directory / CONFIG_FILE).write_text(json.dumps(payload, indent=2))
    write_release_tokenizer(model, directory)
    if stats:
        write_release_stats(directory, stats, getattr(model, "release_processors", None))
    return directory


def write_release_tokenizer(model: nn.Module, directory: Path) -> list[str]:
    """The model's tokenizer (a release's own, else the offline default with the placeholders) and the
    release's other processor files: a fine-tune keeps tokenizing as the release did, and the folder
    is complete for loaders that read the tokenizer from it."""
    tokenizer = getattr(model, "text_tokenizer", None) or load_text_tokenizer(tokens=model.config.tokens)
    check_special_tokens(tokenizer, model.config.tokens, f"the tokenizer of {model.config.name}")
    for name, text in (getattr(model, "release_files", None) or {}).items():
        (directory / name).write_text(text)
    return save_text_tokenizer(tokenizer, directory)


# -- normaliser statistics --------------------------------------------------------------------------


def _step(path: Path, file: str, registry: str) -> tuple[dict, dict] | None:
    """(pipeline json, its ``registry`` step) or None when the file is absent."""
    if not (path / file).is_file():
        return None
    pipeline = json.loads((path / file).read_text())
    step = next((s for s in pipeline.get("steps", []) if s.get("registry_name") == registry), None)
    if step is None:
        raise PolicyError(f"{path / file} has no {registry} step")
    return pipeline, step


def read_release_stats(path: str | Path) -> dict[str, NormStats]:
    """q01/q99 of ``action`` and ``observation.state`` from the saved normaliser; {} when there is none."""
    path = Path(path)
    found = _step(path, PRE_FILE, NORMALIZER)
    if found is None or "state_file" not in found[1]:
        return {}
    state_file = path / found[1]["state_file"]
    if not state_file.is_file():
        raise PolicyError(f"{path / PRE_FILE} names {state_file.name}, which does not exist")
    stats: dict[str, NormStats] = {}
    with safe_open(str(state_file), framework="pt") as f:
        keys = set(f.keys())
        for feature in (ACTION_FEATURE, STATE_FEATURE):
            if {f"{feature}.q01", f"{feature}.q99"} <= keys:
                q01, q99 = (f.get_tensor(f"{feature}.{q}").float().tolist() for q in ("q01", "q99"))
                stats[feature] = NormStats(tuple(q01), tuple(q99), (True,) * len(q01), 0)
    return stats


def _processors(path: Path) -> dict[str, dict]:
    """The release's processor pipelines, kept so a save writes the same steps back."""
    return {f: json.loads((path / f).read_text()) for f in (PRE_FILE, POST_FILE) if (path / f).is_file()}


def _stat_tensors(stats: Mapping[str, NormStats], features: tuple[str, ...]) -> dict[str, torch.Tensor]:
    out = {}
    for feature in features:
        if feature in stats:
            s = stats[feature]
            out[f"{feature}.q01"] = torch.tensor(s.q01, dtype=torch.float32)
            out[f"{feature}.q99"] = torch.tensor(s.q99, dtype=torch.float32)
    return out


def write_release_stats(directory: Path, stats: Mapping[str, NormStats], processors: Mapping[str, dict] | None) -> None:
    """LeRobot's processor files: the normaliser reads state and action, the unnormaliser action."""
    per_row = [f for f in (STATE_FEATURE, ACTION_FEATURE) if f in stats and stats[f].rows > 1]
    if per_row:
        raise PolicyError(
            f"{per_row} hold quantiles per chunk row; LeRobot's normaliser in the released layout takes one "
            "q01/q99 per dimension (train from a release with its statistics, or with pooled ones)"
        )
    features = {
        f: {"type": "STATE" if f == STATE_FEATURE else "ACTION", "shape": [stats[f].dim]}
        for f in (STATE_FEATURE, ACTION_FEATURE)
        if f in stats
    }
    norm_map = {"VISUAL": "IDENTITY", "STATE": "QUANTILES", "ACTION": "QUANTILES"}
    plans = (
        (PRE_FILE, "policy_preprocessor", NORMALIZER, (STATE_FEATURE, ACTION_FEATURE), 1.0),
        (POST_FILE, "policy_postprocessor", UNNORMALIZER, (ACTION_FEATURE,), 0.0),
    )
    for file, name, registry, feats, eps in plans:
        pipeline = dict((processors or {}).get(file) or {"name": name, "steps": []})
        steps = [dict(s) for s in pipeline.get("steps", [])]
        index = next((i for i, s in enumerate(steps) if s.get("registry_name") == registry), None)
        if index is None:
            steps.append({"registry_name": registry})
            index = len(steps) - 1
        # eps as the release: q01 == q99 divides by one; the inverse keeps the zero range.
        config = {
            "eps": eps,
            "norm_map": norm_map,
            **(steps[index].get("config") or {}),
            "features": {f: features[f] for f in feats if f in features} if registry == UNNORMALIZER else features,
        }
        state_file = f"{name}_step_{index}_{registry}.safetensors"
        steps[index] = {**steps[index], "config": config, "state_file": state_file}
        save_file(_stat_tensors(stats, feats), str(directory / state_file))
        (directory / file).write_text(json.dumps({**pipeline, "steps": steps}, indent=2))
