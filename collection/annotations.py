"""Episode annotations stored beside a LeRobot dataset in ``meta/wall_annotations.json``.

The file is versioned JSON, rewritten atomically (temporary file + ``os.replace``) on every save, so
the studio, training and the recorder can read it at any time. Format, version 1::

    {
      "version": 1,
      "episodes": {
        "<episode_index>": {                      # the LeRobot episode_index, as a string key
          "episode_index": 7,
          "task": "block_sorting",                # sim task registry name
          "robot": "aloha",                       # robot registry name
          "source": "scripted",                   # one of SOURCES: scripted | teleop | rollout
          "seed": 7,                              # layout seed, or null
          "instruction": "Sort the blocks ...",   # goal-level instruction (the LeRobot task string)
          "paraphrases": ["...", "..."],          # alternative wordings of the instruction
          "segments": [                           # step-level sub-instructions over frames
            {"text": "pick up the red block", "start": 0, "end": 95}    # frames [start, end)
          ],
          "rubric": [                             # automatic rubric timeline, in scoring order
            {"key": "place_red", "points": 2.0, "frame": 95, "time": 3.17}
          ],
          "rubric_overrides": {                   # a human's verdict per rubric item (empty until edited)
            "place_red": {"scored": false, "points": 2.0, "note": "fell off the tray"}
          },
          "progress": 20.0,                       # automatic task progress in percent (score / 10 * 100)
          "success": false,                       # every rubric step scored
          "tags": ["demo"],
          "num_frames": 300,
          "mcap": "mcap/episode_000007.mcap",     # path relative to the dataset root, or null
          "extra": {}                             # free-form JSON (e.g. the checkpoint of a rollout)
        }
      }
    }

Several writers share the file (the recorder's save thread, the studio's editor, training's
filters): change it inside ``with Annotations.edit(root) as ann: ...``, which holds an exclusive
lock while it reloads, lets you change and saves, so no writer overwrites another's changes.

An episode is listed here only once the LeRobot dataset holds it: the recorder writes this file as
the last step of saving an episode, which makes it the commit record of the save (see
``collection.journal``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from collection.atomic import write_json_atomic
from collection.errors import CollectionError

VERSION = 1
ANNOTATIONS_PATH = "meta/wall_annotations.json"
LOCK_PATH = "meta/.wall_annotations.lock"
SOURCES = ("scripted", "teleop", "rollout")
MAX_SCORE = 10.0


@dataclass(frozen=True)
class Segment:
    text: str
    start: int  # first frame
    end: int  # one past the last frame


@dataclass(frozen=True)
class RubricMark:
    key: str
    points: float
    frame: int
    time: float


@dataclass(frozen=True)
class RubricOverride:
    scored: bool
    points: float
    note: str = ""


@dataclass(frozen=True)
class EpisodeAnnotation:
    task: str
    robot: str
    source: str
    instruction: str
    episode_index: int = -1  # assigned by the recorder when the episode is saved
    seed: int | None = None
    paraphrases: tuple[str, ...] = ()
    segments: tuple[Segment, ...] = ()
    rubric: tuple[RubricMark, ...] = ()
    rubric_overrides: dict[str, RubricOverride] = field(default_factory=dict)
    progress: float = 0.0
    success: bool = False
    tags: tuple[str, ...] = ()
    num_frames: int = 0
    mcap: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise CollectionError(f"annotation source {self.source!r} is not one of {list(SOURCES)}")
        for s in self.segments:
            if not 0 <= s.start < s.end or (self.num_frames and s.end > self.num_frames):
                raise CollectionError(
                    f"segment {s.text!r} spans frames [{s.start}, {s.end}), "
                    f"outside the episode's {self.num_frames} frames"
                )

    def scored_keys(self) -> set[str]:
        """Rubric items scored once human overrides are applied."""
        keys = {m.key for m in self.rubric}
        for key, o in self.rubric_overrides.items():
            (keys.add if o.scored else keys.discard)(key)
        return keys

    def effective_progress(self) -> float:
        """Task progress in percent after human overrides."""
        points = {m.key: m.points for m in self.rubric}
        points.update({k: o.points for k, o in self.rubric_overrides.items()})
        return 100.0 * sum(points[k] for k in self.scored_keys()) / MAX_SCORE

    def to_json(self) -> dict:
        out = asdict(self)
        out["rubric_overrides"] = {k: asdict(v) for k, v in self.rubric_overrides.items()}
        return out

    @classmethod
    def from_json(cls, d: dict) -> EpisodeAnnotation:
        try:
            return cls(
                task=str(d["task"]),
                robot=str(d["robot"]),
                source=str(d["source"]),
                instruction=str(d["instruction"]),
                episode_index=int(d["episode_index"]),
                seed=None if d.get("seed") is None else int(d["seed"]),
                paraphrases=tuple(str(p) for p in d.get("paraphrases", ())),
                segments=tuple(Segment(str(s["text"]), int(s["start"]), int(s["end"])) for s in d.get("segments", ())),
                rubric=tuple(
                    RubricMark(str(m["key"]), float(m["points"]), int(m["frame"]), float(m["time"]))
                    for m in d.get("rubric", ())
                ),
                rubric_overrides={
                    str(k): RubricOverride(bool(v["scored"]), float(v["points"]), str(v.get("note", "")))
                    for k, v in d.get("rubric_overrides", {}).items()
                },
                progress=float(d.get("progress", 0.0)),
                success=bool(d.get("success", False)),
                tags=tuple(str(t) for t in d.get("tags", ())),
                num_frames=int(d.get("num_frames", 0)),
                mcap=d.get("mcap"),
                extra=dict(d.get("extra", {})),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise CollectionError(f"malformed episode annotation ({type(e).__name__}: {e})") from None


class Annotations:
    """All episode annotations of one dataset; ``save()`` writes them back atomically."""

    def __init__(self, root: str | Path, episodes: dict[int, EpisodeAnnotation] | None = None):
        self.root = Path(root)
        self._episodes: dict[int, EpisodeAnnotation] = dict(episodes or {})

    @property
    def path(self) -> Path:
        return self.root / ANNOTATIONS_PATH

    @classmethod
    def load(cls, root: str | Path) -> Annotations:
        """Read ``meta/wall_annotations.json`` under ``root`` (an absent file means no annotations)."""
        path = Path(root) / ANNOTATIONS_PATH
        if not path.exists():
            return cls(root)
        try:
            doc = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CollectionError(f"{path} is not valid JSON: {e}") from None
        if not isinstance(doc, dict) or doc.get("version") != VERSION:
            got = doc.get("version") if isinstance(doc, dict) else type(doc).__name__
            raise CollectionError(f"{path}: unsupported annotations version {got!r}; this code reads {VERSION}")
        episodes = {}
        for key, entry in doc.get("episodes", {}).items():
            try:
                ann = EpisodeAnnotation.from_json(entry)
            except CollectionError as e:
                raise CollectionError(f"{path}: episode {key}: {e}") from None
            if str(ann.episode_index) != key:
                raise CollectionError(f"{path}: episode key {key!r} holds episode_index {ann.episode_index}")
            episodes[ann.episode_index] = ann
        return cls(root, episodes)

    @classmethod
    @contextlib.contextmanager
    def edit(cls, root: str | Path) -> Iterator[Annotations]:
        """Load under an exclusive lock, yield for changes, save on a clean exit."""
        lock = Path(root) / LOCK_PATH
        lock.parent.mkdir(parents=True, exist_ok=True)
        with open(lock, "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)  # blocks other threads and processes, released on close
            ann = cls.load(root)
            yield ann
            ann.save()

    def indices(self) -> list[int]:
        return sorted(self._episodes)

    def __contains__(self, episode_index: int) -> bool:
        return episode_index in self._episodes

    def __len__(self) -> int:
        return len(self._episodes)

    def get(self, episode_index: int) -> EpisodeAnnotation:
        try:
            return self._episodes[episode_index]
        except KeyError:
            raise CollectionError(
                f"no annotation for episode {episode_index}; annotated episodes: {self.indices()}"
            ) from None

    def set(self, annotation: EpisodeAnnotation) -> None:
        if annotation.episode_index < 0:
            raise CollectionError("annotation has no episode_index; set it before storing it")
        self._episodes[annotation.episode_index] = annotation

    def update(self, episode_index: int, **changes) -> EpisodeAnnotation:
        """Replace some fields of one episode's annotation (e.g. ``tags=...``, ``rubric_overrides=...``)."""
        if "episode_index" in changes:
            raise CollectionError("an annotation's episode_index is fixed by the dataset; it cannot be changed")
        ann = replace(self.get(episode_index), **changes)
        self.set(ann)
        return ann

    def remove(self, episode_index: int) -> None:
        self._episodes.pop(episode_index, None)

    def to_json(self) -> dict:
        return {"version": VERSION, "episodes": {str(i): self._episodes[i].to_json() for i in self.indices()}}

    def save(self) -> Path:
        write_json_atomic(self.path, self.to_json())
        return self.path
