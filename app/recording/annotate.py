"""Edits to a dataset's episode annotations (``meta/wall_annotations.json``), saved atomically.

Every edit method saves at once, so an edit survives a server restart the moment it is acknowledged.
Rubric items keep the simulator's automatic score; a human override, when set, wins
(``EpisodeAnnotation.scored_keys`` / ``effective_progress`` apply it).
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

from app.errors import AppError


def _ann():
    from collection import annotations

    return annotations


class AnnotationEditor:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.annotations = _ann().Annotations.load(self.root)

    def get(self, episode: int):
        try:
            return self.annotations.get(int(episode))
        except Exception as e:  # noqa: BLE001 - CollectionError names the annotated episodes
            raise AppError(str(e)) from None

    def _update(self, episode: int, **changes):
        # Re-read under the file lock: a recorder may have committed a new episode since we loaded.
        try:
            with _ann().Annotations.edit(self.root) as fresh:
                ann = fresh.update(int(episode), **changes)
        except Exception as e:  # noqa: BLE001 - CollectionError / validation errors name the problem
            raise AppError(str(e)) from None
        self.annotations = fresh
        return ann

    # -- text ----------------------------------------------------------------------------------------

    def set_instruction(self, episode: int, text: str):
        text = text.strip()
        if not text:
            raise AppError("the goal-level instruction cannot be empty")
        return self._update(episode, instruction=text)

    def set_paraphrases(self, episode: int, paraphrases: list[str]):
        return self._update(episode, paraphrases=tuple(p.strip() for p in paraphrases if p.strip()))

    def add_segment(self, episode: int, start: int, end: int, text: str):
        """A step-level sub-instruction over frames ``[start, end)``; segments are kept sorted by start."""
        text = text.strip()
        if not text:
            raise AppError("a segment needs a sub-instruction text")
        ann = self.get(episode)
        start, end = int(start), int(end)
        if not 0 <= start < end <= ann.num_frames:
            raise AppError(
                f"segment [{start}, {end}) must satisfy 0 <= start < end <= {ann.num_frames} (episode length)"
            )
        seg = _ann().Segment(text, start, end)
        segs = sorted((*ann.segments, seg), key=lambda s: (s.start, s.end))
        return self._update(episode, segments=tuple(segs))

    def remove_segment(self, episode: int, index: int):
        segs = list(self.get(episode).segments)
        if not 0 <= int(index) < len(segs):
            raise AppError(f"segment {index} does not exist; episode {episode} has segments 0..{len(segs) - 1}")
        del segs[int(index)]
        return self._update(episode, segments=tuple(segs))

    # -- scores ----------------------------------------------------------------------------------------

    def rubric_keys(self, episode: int) -> list[str]:
        """The task's rubric items (every step, scored or not), in the task's order."""
        from sim.tasks import get_task

        ann = self.get(episode)
        try:
            return [s.key for s in get_task(ann.task).steps]
        except Exception:  # noqa: BLE001 - a task that no longer exists: fall back to what was recorded
            return [m.key for m in ann.rubric] + [
                k for k in ann.rubric_overrides if k not in {m.key for m in ann.rubric}
            ]

    def set_override(self, episode: int, key: str, scored: bool | None, note: str = ""):
        """Human verdict on one rubric item; ``None`` removes it (the sim's score applies again)."""
        keys = self.rubric_keys(episode)
        if key not in keys:
            raise AppError(f"rubric item {key!r} is not in this task; valid: {', '.join(keys)}")
        ann = self.get(episode)
        overrides = dict(ann.rubric_overrides)
        if scored is None:
            overrides.pop(key, None)
        else:
            overrides[key] = _ann().RubricOverride(bool(scored), self._points(ann, key), note)
        return self._update(episode, rubric_overrides=overrides)

    @staticmethod
    def _points(ann, key: str) -> float:
        for m in ann.rubric:
            if m.key == key:
                return m.points
        from sim.tasks.base import get_task

        return float(get_task(ann.task).step(key).points)

    def set_success(self, episode: int, success: bool | None):
        """Human success verdict; the sim's verdict is kept in ``extra['auto_success']``. ``None`` restores it."""
        ann = self.get(episode)
        extra = dict(ann.extra)
        auto = bool(extra.get("auto_success", ann.success))
        if success is None:
            extra.pop("auto_success", None)
            return self._update(episode, success=auto, extra=extra)
        extra["auto_success"] = auto
        return self._update(episode, success=bool(success), extra=extra)

    def set_tags(self, episode: int, tags: list[str]):
        clean = tuple(dict.fromkeys(t.strip() for t in tags if t.strip()))
        return self._update(episode, tags=clean)

    # -- deletion --------------------------------------------------------------------------------------

    def delete_episode(self, episode: int) -> int:
        """Remove an episode from the dataset (LeRobot rewrites it without it); returns episodes left.

        Later episodes shift down by one, in the data and in the annotations (MCAP files are renamed).
        """
        from lerobot.datasets.dataset_tools import delete_episodes
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        episode = int(episode)
        ds = LeRobotDataset(f"local/{self.root.name}", root=self.root)
        total = ds.meta.total_episodes
        if not 0 <= episode < total:
            raise AppError(f"episode {episode} does not exist; {self.root.name!r} has episodes 0..{total - 1}")
        if total == 1:
            raise AppError("cannot delete the only episode of a dataset; delete the dataset folder instead")
        tmp = self.root.with_name(f".{self.root.name}.deleting")
        shutil.rmtree(tmp, ignore_errors=True)
        delete_episodes(ds, [episode], output_dir=tmp, repo_id=f"local/{self.root.name}")
        kept = self._reindexed(episode)
        self._move_extras(tmp, episode, total)
        kept.root = tmp
        kept.save()
        old = self.root.with_name(f".{self.root.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        self.root.rename(old)
        tmp.rename(self.root)
        shutil.rmtree(old, ignore_errors=True)
        self.annotations = _ann().Annotations.load(self.root)
        return total - 1

    def _reindexed(self, deleted: int):
        mod = _ann()
        out = mod.Annotations(self.root)
        for i in self.annotations.indices():
            if i == deleted:
                continue
            a = self.annotations.get(i)
            j = i - 1 if i > deleted else i
            out.set(replace(a, episode_index=j, mcap=_mcap_name(j) if a.mcap else None))
        return out

    def _move_extras(self, tmp: Path, deleted: int, total: int) -> None:
        """Carry what is not part of LeRobot's layout over: MCAP files (renumbered) and stopped
        episodes still waiting to be saved (their pending files are numbered by hand-over, not index)."""
        from collection import PENDING_DIR

        if (self.root / PENDING_DIR).is_dir():
            shutil.copytree(self.root / PENDING_DIR, tmp / PENDING_DIR)
        for i in range(total):
            src = self.root / _mcap_name(i)
            if i == deleted or not src.is_file():
                continue
            dst = tmp / _mcap_name(i - 1 if i > deleted else i)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)


def _mcap_name(index: int) -> str:
    from collection.recorder import mcap_path

    return mcap_path(index)
