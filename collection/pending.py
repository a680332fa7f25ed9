"""Stopped episodes waiting for their save, kept on disk so a killed process does not lose them.

Saving is slow (rendering, video encoding), so several stopped episodes can wait in the recorder's
save queue. ``Recorder.save_episode_async`` therefore writes each one here before queueing it, the
save deletes it once the episode is committed, and the next recorder to open the dataset saves what
is left, in hand-over order. Layout under ``<dataset>/.wall_pending/``::

    000003.npz    numeric arrays only, read with ``np.load(..., allow_pickle=False)``:
                    state (N, S) float32, action (N, 26) float32, joint_targets (N, J) float32,
                    physics_state (N, P) float64, time (N,) float64,
                    ee_pos.<k> (N, 3), ee_quat.<k> (N, 4) float64 — arm k of the record's "arms",
                      NaN where that frame has no pose,
                    image_frames (M,) int64 and image.<camera> (M, H, W, 3) uint8 for the frames
                      recorded with images (the others are rendered from physics_state at save)
    000003.json   version, instruction, annotation, per-frame events, the caller's context

The number orders the hand-overs. The npz is written first and the JSON last, each atomically, so
a JSON always names a complete npz. Anything that cannot be read back is moved aside with a
``.broken`` suffix (never deleted) and reported, and never stops a dataset from opening.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from collection.annotations import EpisodeAnnotation
from collection.atomic import atomic_path, write_json_atomic
from collection.errors import CollectionError
from collection.frame import RecordedFrame

PENDING_DIR = ".wall_pending"
VERSION = 1
BROKEN = ".broken"
_VECTORS = ("state", "action", "joint_targets", "physics_state")

FrameCheck = Callable[[RecordedFrame], RecordedFrame]  # the recorder's per-frame schema check


@dataclass(frozen=True)
class PendingEpisode:
    """A stopped episode on disk whose save has not been committed."""

    name: str  # the hand-over number, e.g. "000003"
    instruction: str
    annotation: EpisodeAnnotation
    num_frames: int
    needs_render: bool  # some frames were recorded without images
    context: dict = field(default_factory=dict)  # the caller's JSON, e.g. what builds its renderer


class PendingStore:
    """The ``.wall_pending`` folder of one dataset."""

    def __init__(self, root: Path):
        self.root = root
        self.dir = root / PENDING_DIR
        self._next = 0

    # -- writing ---------------------------------------------------------------------------------

    def write(self, instruction: str, frames: list[RecordedFrame], annotation: EpisodeAnnotation, context: dict) -> str:
        """Store an episode durably; returns its name. Raises CollectionError if it cannot."""
        number = self._free_number()
        name = f"{number:06d}"
        arms = sorted({arm for f in frames for arm in f.ee_poses})
        record = {
            "version": VERSION,
            "instruction": instruction,
            "num_frames": len(frames),
            "arms": arms,
            "events": {str(k): list(f.events) for k, f in enumerate(frames) if f.events},
            "annotation": annotation.to_json(),
            "context": context,
        }
        try:
            text = json.dumps(record)  # fail before anything is written if the context is not JSON
            with atomic_path(self.dir / f"{name}.npz") as tmp, open(tmp, "wb") as fh:
                np.savez(fh, **_arrays(frames, arms))
            write_json_atomic(self.dir / f"{name}.json", json.loads(text))
        except (OSError, TypeError, ValueError) as e:
            (self.dir / f"{name}.npz").unlink(missing_ok=True)
            raise CollectionError(f"could not store the stopped episode in {self.dir}: {e}") from e
        self._next = number + 1
        return name

    def _free_number(self) -> int:
        """Past every number this store wrote and every one on disk: the studio writes here while
        its save process (``collection.save_process``) saves and removes what it was handed."""
        stems = [p.name.split(".")[0] for p in self.dir.iterdir()] if self.dir.is_dir() else []
        return max([self._next - 1, *(int(s) for s in stems if s.isdigit())]) + 1

    def remove(self, name: str) -> None:
        """Forget an episode once its save is committed (the JSON first: it is the record)."""
        (self.dir / f"{name}.json").unlink(missing_ok=True)
        (self.dir / f"{name}.npz").unlink(missing_ok=True)

    # -- reading ---------------------------------------------------------------------------------

    def scan(self, check: FrameCheck) -> tuple[list[PendingEpisode], list[str]]:
        """Every readable pending episode in hand-over order, and a message per one moved aside."""
        if not self.dir.is_dir():
            return [], []
        for tmp in self.dir.glob(".*"):  # an atomic write cut short by a kill
            tmp.unlink(missing_ok=True)
        names = sorted({p.name.split(".")[0] for p in self.dir.iterdir()})
        numbered = [int(n) for n in names if n.isdigit()]
        self._next = max(numbered, default=-1) + 1
        found, problems = [], []
        for name in names:
            if not (self.dir / f"{name}.npz").exists() and not (self.dir / f"{name}.json").exists():
                continue  # only .broken leftovers of earlier opens
            try:
                found.append(self.entry(name, check))
            except CollectionError as e:
                problems.append(self._set_aside(name, str(e)))
        return found, problems

    def load_frames(self, name: str, check: FrameCheck) -> list[RecordedFrame]:
        record = self._record(name)
        return [check(f) for f in _frames(self._arrays(name), record)]

    def entry(self, name: str, check: FrameCheck) -> PendingEpisode:
        """The pending episode ``name``, read back whole (a CollectionError says what is wrong with it)."""
        record = self._record(name)
        frames = self.load_frames(name, check)  # the whole file must read back, not just its record
        try:
            annotation = EpisodeAnnotation.from_json(record["annotation"])
        except (KeyError, TypeError, ValueError, CollectionError) as e:
            raise CollectionError(f"its annotation is malformed: {e!r}") from e
        context = record.get("context", {})
        if not isinstance(record.get("instruction"), str) or not record["instruction"] or not isinstance(context, dict):
            raise CollectionError("its record has no instruction or a context that is not an object")
        return PendingEpisode(
            name=name,
            instruction=record["instruction"],
            annotation=annotation,
            num_frames=len(frames),
            needs_render=any(f.images is None for f in frames),
            context=context,
        )

    def _record(self, name: str) -> dict:
        path = self.dir / f"{name}.json"
        if not path.is_file():
            raise CollectionError(f"{path.name} is missing (the hand-over was cut short)")
        try:
            record = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CollectionError(f"{path.name} is not readable JSON: {e}") from e
        if not isinstance(record, dict) or record.get("version") != VERSION:
            raise CollectionError(f"{path.name} is not a version-{VERSION} pending-episode record")
        return record

    def _arrays(self, name: str) -> dict[str, np.ndarray]:
        path = self.dir / f"{name}.npz"
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise CollectionError(f"{path.name} is not a readable npz file: {e!r}") from e
        odd = [k for k, a in arrays.items() if a.dtype.kind not in "fiu"]
        if odd:
            raise CollectionError(f"{path.name} holds non-numeric arrays {odd}")
        return arrays

    def _set_aside(self, name: str, why: str) -> str:
        moved = []
        for suffix in (".npz", ".json"):
            path = self.dir / f"{name}{suffix}"
            if path.exists():
                target = path.with_name(path.name + BROKEN)
                path.replace(target)
                moved.append(target.name)
        return f"pending episode {name} in {self.dir} could not be read ({why}); kept aside as {', '.join(moved)}"

    # -- rebuilding an empty dataset -------------------------------------------------------------

    @property
    def _aside(self) -> Path:
        return self.root.parent / f".{self.root.name}{PENDING_DIR}"

    def move_out(self) -> None:
        """Park the folder beside the dataset while the dataset folder itself is recreated."""
        if self.dir.is_dir():
            shutil.rmtree(self._aside, ignore_errors=True)
            self.dir.replace(self._aside)

    def move_back(self) -> None:
        """Undo :meth:`move_out` (also after a kill between the two)."""
        if self._aside.is_dir() and not self.dir.exists() and self.root.is_dir():
            self._aside.replace(self.dir)


def _arrays(frames: list[RecordedFrame], arms: list[str]) -> dict[str, np.ndarray]:
    out = {name: np.stack([getattr(f, name) for f in frames]) for name in _VECTORS}
    out["time"] = np.array([f.time for f in frames], np.float64)
    for k, arm in enumerate(arms):
        pos = np.full((len(frames), 3), np.nan)
        quat = np.full((len(frames), 4), np.nan)
        for i, f in enumerate(frames):
            if arm in f.ee_poses:
                pos[i], quat[i] = f.ee_poses[arm]
        out[f"ee_pos.{k}"], out[f"ee_quat.{k}"] = pos, quat
    with_images = [i for i, f in enumerate(frames) if f.images is not None]
    out["image_frames"] = np.array(with_images, np.int64)
    if with_images:
        for cam in frames[with_images[0]].images:
            out[f"image.{cam}"] = np.stack([frames[i].images[cam] for i in with_images])  # (M, H, W, 3)
    return out


def _frames(arrays: dict[str, np.ndarray], record: dict) -> list[RecordedFrame]:
    n = record.get("num_frames")
    arms = record.get("arms", [])
    events = record.get("events", {})
    if not isinstance(n, int) or n <= 0 or not isinstance(arms, list) or not isinstance(events, dict):
        raise CollectionError("its record lacks a positive num_frames, an arms list or an events object")
    per_frame = [*_VECTORS, "time"] + [f"ee_{w}.{k}" for k in range(len(arms)) for w in ("pos", "quat")]
    missing = [k for k in [*per_frame, "image_frames"] if k not in arrays]
    if missing:
        raise CollectionError(f"its npz lacks arrays {missing}")
    for key in per_frame:
        if arrays[key].shape[0] != n:
            raise CollectionError(f"array {key!r} has {arrays[key].shape[0]} rows, the record says {n} frames")
    cams = [k[len("image.") :] for k in arrays if k.startswith("image.")]
    rows = arrays["image_frames"]
    if rows.ndim != 1 or rows.dtype.kind not in "iu" or (rows.size and (rows.min() < 0 or rows.max() >= n)):
        raise CollectionError("its image_frames are not frame numbers of this episode")
    if any(arrays[f"image.{c}"].shape[0] != rows.size for c in cams) or (rows.size and not cams):
        raise CollectionError("its image arrays do not match image_frames")
    images = {int(i): {c: arrays[f"image.{c}"][j] for c in cams} for j, i in enumerate(rows)}
    out = []
    for i in range(n):
        poses = {}
        for k, arm in enumerate(arms):
            pos, quat = arrays[f"ee_pos.{k}"][i], arrays[f"ee_quat.{k}"][i]
            if not np.isnan(pos).any():
                poses[str(arm)] = (pos, quat)
        out.append(
            RecordedFrame(
                state=arrays["state"][i],
                action=arrays["action"][i],
                joint_targets=arrays["joint_targets"][i],
                physics_state=arrays["physics_state"][i],
                time=float(arrays["time"][i]),
                images=images.get(i),
                ee_poses=poses,
                events=tuple(str(e) for e in events.get(str(i), ())),
            )
        )
    return out
