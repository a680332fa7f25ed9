"""Find the files of a checkpoint on disk without importing any training code.

Three layouts are accepted, each named by a folder:

- a run dir (``RUN_DIR/latest`` pointer and/or ``RUN_DIR/checkpoints/step_N/``): its latest checkpoint;
- a training checkpoint (``step_N/`` with ``trainer.json``, ``model/`` and ``norm_stats.json``);
- a bare model folder (``config.json`` + ``model.safetensors``) with ``norm_stats.json`` beside it,
  or a released Wall-OSS-0.5 folder (either layout) with its ``policy_preprocessor.json``.

Only JSON and safetensors are read. The ``latest`` pointer must stay inside the run dir.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policy.data.normalize import FORMAT as STATS_FORMAT
from policy.data.normalize import NormStats, load_stats
from policy.errors import PolicyError

LATEST, CHECKPOINTS, TRAINER_FILE, MODEL_CONFIG, STATS_FILE = (
    "latest",
    "checkpoints",
    "trainer.json",
    "config.json",
    "norm_stats.json",
)
RELEASE_STATS = "policy_preprocessor.json"  # a released Wall-OSS-0.5 folder's normaliser pipeline


@dataclass(frozen=True)
class CheckpointFiles:
    directory: Path  # the checkpoint folder that was resolved
    model_dir: Path  # config.json + model.safetensors
    stats_path: Path | None
    meta: dict[str, Any] = field(default_factory=dict)  # trainer.json, or {} for a bare model folder

    @property
    def step(self) -> int | None:
        return int(self.meta["step"]) if "step" in self.meta else None


def is_run_dir(path: Path) -> bool:
    return (path / LATEST).is_file() or (path / CHECKPOINTS).is_dir()


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PolicyError(f"cannot read {path}: {exc}") from exc


def latest_in_run(run_dir: Path) -> Path:
    """The folder ``latest`` names (when it stays inside the run dir), else the newest complete step."""
    root = run_dir.resolve()
    pointer = run_dir / LATEST
    if pointer.is_file():
        target = (run_dir / pointer.read_text().strip()).resolve()
        if target.is_relative_to(root) and (target / TRAINER_FILE).is_file():
            return target
    steps = sorted(p for p in (run_dir / CHECKPOINTS).glob("step_*") if (p / TRAINER_FILE).is_file())
    if not steps:
        raise PolicyError(f"run dir {run_dir} has no complete checkpoint (no checkpoints/step_*/{TRAINER_FILE})")
    return steps[-1]


def resolve_checkpoint(path: str | Path) -> CheckpointFiles:
    p = Path(path)
    if not p.is_dir():
        raise PolicyError(f"checkpoint {p} is not a folder")
    if is_run_dir(p) and not (p / TRAINER_FILE).is_file():
        p = latest_in_run(p)
    if (p / TRAINER_FILE).is_file():
        meta = _read_json(p / TRAINER_FILE)
        model_dir = p / str(meta.get("model") or "model")
        stats = p / str(meta["norm_stats"]) if meta.get("norm_stats") else None
    elif (p / MODEL_CONFIG).is_file():
        meta, model_dir = {}, p
        stats = next((c for c in (p / STATS_FILE, p.parent / STATS_FILE) if c.is_file()), None)
        if stats is None and _is_release(p):  # a released Wall-OSS-0.5 folder: its saved normaliser
            stats = p / RELEASE_STATS if (p / RELEASE_STATS).is_file() else None
    else:
        raise PolicyError(
            f"{p} is not a checkpoint: expected a run dir ({LATEST} or {CHECKPOINTS}/), a training checkpoint "
            f"({TRAINER_FILE}) or a model folder ({MODEL_CONFIG} + model.safetensors)"
        )
    if not (model_dir / MODEL_CONFIG).is_file():
        raise PolicyError(f"checkpoint {p}: model folder {model_dir} has no {MODEL_CONFIG}")
    if stats is not None and not stats.is_file():
        raise PolicyError(f"checkpoint {p} names normalisation stats {stats}, which do not exist")
    return CheckpointFiles(p, model_dir, stats, meta)


def _is_release(path: Path) -> bool:
    payload = _read_json(path / MODEL_CONFIG)
    return isinstance(payload, dict) and ("vlm_config" in payload or "dim_inputs" in payload)


def read_norm_stats(path: Path) -> dict[str, NormStats]:
    """The ``save_stats`` file format, a plain ``{feature: {q01, q99, valid, count}}`` mapping, or a
    released folder's ``policy_preprocessor.json`` (its ``action`` / ``observation.state`` q01/q99)."""
    if path.name == RELEASE_STATS:
        from policy.model.release import read_release_stats

        return read_release_stats(path.parent)
    payload = _read_json(path)
    if isinstance(payload, dict) and payload.get("format") == STATS_FORMAT:
        return load_stats(path)
    if not isinstance(payload, dict) or not all(isinstance(v, dict) for v in payload.values()):
        raise PolicyError(f"{path} is not a normalisation stats file")
    return {name: NormStats.from_dict(d, name) for name, d in payload.items()}
