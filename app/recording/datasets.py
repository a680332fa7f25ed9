"""The dataset browser's model: every dataset folder under the data dir, healthy or broken.

A folder is a dataset when it holds ``meta/info.json``. Anything that goes wrong while reading one
(missing files, bad JSON, a half-written parquet, annotations that do not parse) turns into a
``DatasetSummary`` with ``broken=True`` and the reason, never an exception out of :func:`scan`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from app.errors import AppError
from app.jobs import RUNS_DIR


@dataclass(frozen=True)
class EpisodeSummary:
    index: int
    length: int  # frames
    instruction: str
    progress: float  # percent, human overrides applied
    success: bool
    source: str
    tags: tuple[str, ...] = ()
    annotated: bool = True


@dataclass(frozen=True)
class DatasetSummary:
    name: str
    path: Path
    broken: bool = False
    reason: str = ""
    robot: str = ""
    fps: int = 0
    total_episodes: int = 0
    total_frames: int = 0
    cameras: tuple[str, ...] = ()
    episodes: tuple[EpisodeSummary, ...] = ()
    stats: dict = field(default_factory=dict)  # feature -> {"mean": [...], "std": [...]} (small vectors only)

    @property
    def success_rate(self) -> float:
        eps = [e for e in self.episodes if e.annotated]
        return sum(e.success for e in eps) / len(eps) if eps else 0.0

    @property
    def mean_progress(self) -> float:
        eps = [e for e in self.episodes if e.annotated]
        return sum(e.progress for e in eps) / len(eps) if eps else 0.0


def _read_info(root: Path) -> dict:
    path = root / "meta" / "info.json"
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise AppError(f"{path.relative_to(root.parent)} is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise AppError(f"meta/info.json is not valid JSON ({e})") from None
    if not isinstance(info, dict):
        raise AppError("meta/info.json does not hold a JSON object")
    missing = [k for k in ("fps", "features", "total_episodes") if k not in info]
    if missing:
        raise AppError(f"meta/info.json lacks {missing}")
    return info


def _episode_lengths(root: Path) -> dict[int, int]:
    """Episode index -> length, via LeRobot's own metadata reader (fails on half-written parquet)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id=root.name, root=root)
    eps = meta.episodes
    if eps is None:
        return {}
    return {int(i): int(n) for i, n in zip(eps["episode_index"], eps["length"])}


def _small_stats(root: Path) -> dict:
    path = root / "meta" / "stats.json"
    if not path.exists():
        return {}
    stats = json.loads(path.read_text())
    out = {}
    for key in ("action", "observation.state"):
        if key in stats and "mean" in stats[key]:
            out[key] = {"mean": stats[key]["mean"], "std": stats[key].get("std")}
    return out


def summarize(root: Path) -> DatasetSummary:
    """Read one dataset folder; raises :class:`AppError` (or the reader's exception) when it is broken."""
    from collection.annotations import Annotations

    info = _read_info(root)
    lengths = _episode_lengths(root) if info["total_episodes"] > 0 else {}
    if len(lengths) != info["total_episodes"]:
        raise AppError(f"meta/info.json says {info['total_episodes']} episodes, episode metadata lists {len(lengths)}")
    ann = Annotations.load(root)
    episodes = []
    for i, n in sorted(lengths.items()):
        if i in ann:
            a = ann.get(i)
            episodes.append(EpisodeSummary(i, n, a.instruction, a.effective_progress(), a.success, a.source, a.tags))
        else:
            episodes.append(EpisodeSummary(i, n, "", 0.0, False, "unknown", (), annotated=False))
    cams = tuple(k.split(".", 2)[2] for k in info["features"] if k.startswith("observation.images."))
    return DatasetSummary(
        name=root.name,
        path=root,
        robot=str(info.get("robot_type") or ""),
        fps=int(info["fps"]),
        total_episodes=int(info["total_episodes"]),
        total_frames=int(info.get("total_frames", sum(lengths.values()))),
        cameras=cams,
        episodes=tuple(episodes),
        stats=_small_stats(root),
    )


def scan(data_dir: Path) -> list[DatasetSummary]:
    """All dataset folders directly under ``data_dir``, sorted by name; broken ones carry a reason."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        return []
    out = []
    for child in sorted(data_dir.iterdir()):
        if not child.is_dir() or child.name.startswith(".") or child.name == RUNS_DIR:
            continue  # training runs live beside the datasets, they are not datasets
        if not (child / "meta").is_dir() and not any(child.iterdir()):
            continue  # an empty folder is not a dataset yet
        try:
            out.append(summarize(child))
        except Exception as e:  # noqa: BLE001 - a bad dataset must never take the browser down
            out.append(DatasetSummary(name=child.name, path=child, broken=True, reason=f"{type(e).__name__}: {e}"))
    return out
