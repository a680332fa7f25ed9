"""Episode recording for the studio: one dataset open per name, saved in the background elsewhere.

The control thread only appends small frames (state, action, full physics state) to the dataset's
``collection.save_process.RemoteRecorder``. Everything else happens in the studio's save process
(``collection.save_process``), at a low priority: lerobot's writer and video encoders, the MCAP
files, and the render processes (one per core) that draw each frame's camera images from its
physics state. So a save never holds this process's GIL or costs the control loop a tick, uses the
cores the live loop leaves idle, and the next episode can start while the previous one is written.

A stopped episode is on disk (``collection.pending``) before ``stop`` returns, with its ``EnvSpec``
and render ``Scene`` as context. When a studio starts, every dataset under its data folder that
holds such episodes is opened and they are saved, in hand-over order, before anything new is
recorded into that dataset. ``pending_saves()`` lists each queued save with its progress and ETA.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from app.errors import AppError
from app.live import SAVE_NICE, EnvSpec
from collection.encoding import DEFAULT_CODEC
from collection.names import safe_child
from collection.render_pool import Scene
from collection.save_process import SaveProcess

if TYPE_CHECKING:
    from collection.annotations import EpisodeAnnotation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeMeta:
    """What the studio knows about an episode when it starts."""

    dataset: str
    spec: EnvSpec  # robot, task, seed: reproduces the layout
    instruction: str
    paraphrases: tuple[str, ...] = ()
    step_instructions: tuple[str, ...] = ()
    source: str = "teleop"


@dataclass(frozen=True)
class StoppedEpisode:
    """Where the control thread stopped an episode that is not stored yet (:meth:`RecordingController.take`)."""

    meta: EpisodeMeta
    annotation: EpisodeAnnotation
    frames: int  # the episode ends after this many; the loop records on until it is stored


@dataclass
class SaveRecord:
    dataset: str
    future: concurrent.futures.Future
    queued_at: float = field(default_factory=time.time)

    @property
    def state(self) -> str:
        if not self.future.done():
            return "saving"
        return "failed" if self.future.exception() is not None else "saved"


@dataclass(frozen=True)
class PendingSave:
    """One episode waiting for (or in) its save, as the Data tab shows it."""

    dataset: str
    name: str  # the pending-episode number
    instruction: str
    frames_done: int
    frames_total: int
    saving: bool  # False: queued behind another save
    eta_s: float | None  # seconds until this one is saved (None until a rate is known)

    @property
    def fraction(self) -> float:
        return self.frames_done / self.frames_total if self.frames_total else 0.0


@dataclass(frozen=True)
class RecordingStatus:
    recording: bool
    dataset: str | None
    frames: int
    elapsed_s: float  # wall time since start
    saving: int  # saves queued or running
    saved_this_session: int
    last_error: str | None
    episodes_in_dataset: int | None  # saved episodes of the current/last dataset
    notices: tuple[str, ...] = ()  # e.g. pending episodes of an earlier run that could not be read


def _scene(spec: EnvSpec, schema) -> Scene:
    return Scene(spec.robot, spec.task, spec.seed, tuple(schema.image_size), spec.fps, tuple(schema.cameras))


class RecordingController:
    """Start / add / stop / discard episodes; thread-safety is the caller's (the studio holds the loop lock)."""

    def __init__(
        self, data_dir: Path, vcodec: str = DEFAULT_CODEC, write_mcap: bool = True, render_workers: int | None = None
    ) -> None:
        self.data_dir = Path(data_dir)
        self.vcodec = vcodec
        self.write_mcap = write_mcap
        self.saver = SaveProcess(render_workers, nice=SAVE_NICE)
        self._recorders: dict[str, object] = {}  # name -> collection.save_process.RemoteRecorder
        self._lock = threading.RLock()  # opening a recorder: the studio's threads and the resume thread
        self.active: EpisodeMeta | None = None
        self._started_at = 0.0
        self._frames = 0
        self._stopping = False  # from take() until end(): a second stop or a discard is refused
        self.saves: list[SaveRecord] = []
        self._last_dataset: str | None = None
        self.notices: list[str] = []

    # -- datasets ----------------------------------------------------------------------------------

    def recorder(self, name: str, schema):
        """The (cached) recorder of dataset ``name``; creates or resumes it in the save process (a
        dead save process is restarted). Schema mismatches raise."""
        with self._lock:
            rec = self._recorders.get(name)
            if rec is not None and not rec.usable:
                rec = self._recorders.pop(name)  # its save process died: open it in a new one
                rec = None
            if rec is not None:
                if rec.schema != schema:
                    diff = [
                        f
                        for f in ("robot", "fps", "cameras", "image_size")
                        if getattr(rec.schema, f) != getattr(schema, f)
                    ]
                    raise AppError(
                        f"dataset {name!r} was recorded with a different setup "
                        f"({', '.join(diff) or 'state layout'}); pick another dataset name"
                    )
                return rec
            root = safe_child(self.data_dir, name, "dataset name")
            rec = self.saver.open(root, schema, vcodec=self.vcodec, write_mcap=self.write_mcap)
            self._recorders[name] = rec
            # Episodes a killed studio had stopped are saved first, and show as saves of this session.
            self.saves.extend(SaveRecord(name, f) for f in rec.resumed)
            self.notices.extend(rec.pending_problems)
            return rec

    def resume_pending(self) -> list[str]:
        """Open every dataset under the data folder that holds stopped, unsaved episodes, which queues
        their saves; returns the datasets opened. Problems become notices, never exceptions."""
        import json

        from collection.features import DatasetSchema
        from collection.pending import PENDING_DIR
        from sim.robots import get_robot

        opened = []
        if not self.data_dir.is_dir():
            return opened
        for root in sorted(self.data_dir.iterdir()):
            if root.name.startswith(".") or not any((root / PENDING_DIR).glob("*.json")):
                continue
            try:
                info = json.loads((root / "meta" / "info.json").read_text())
                mask = get_robot(str(info.get("robot_type"))).dof_mask
                self.recorder(root.name, DatasetSchema.from_info(info, mask))
                opened.append(root.name)
            except Exception as e:  # noqa: BLE001 - one unreadable dataset must not stop the others
                self.notices.append(f"could not resume the pending saves of {root.name!r}: {type(e).__name__}: {e}")
                log.warning("%s", self.notices[-1])
        return opened

    def resume_pending_in_background(self) -> threading.Thread:
        """Start the save process and :meth:`resume_pending`, on a thread of their own (the process
        imports lerobot and opening datasets takes a moment: the first Record need not wait for it)."""

        def run() -> None:
            try:
                self.saver.start()
            except Exception as e:  # noqa: BLE001 - the first Record tries again and reports it
                log.warning("the save process did not start: %s", e)
                return
            self.resume_pending()

        thread = threading.Thread(target=run, name="wall-resume-pending", daemon=True)
        thread.start()
        return thread

    def release(self, name: str) -> None:
        """Close dataset ``name``'s recorder so the dataset can be rewritten (episode deletion)."""
        if self.is_busy(name):
            raise AppError(f"dataset {name!r} is being recorded or saved; wait until it is idle")
        with self._lock:
            rec = self._recorders.pop(name, None)
        if rec is not None:
            rec.close()

    def is_busy(self, name: str) -> bool:
        """Whether the studio is writing to ``name`` right now (the browser shows it as 'saving')."""
        rec = self._recorders.get(name)
        return (
            (self.active is not None and self.active.dataset == name)
            or any(s.dataset == name and s.state == "saving" for s in self.saves)
            or (rec is not None and bool(rec.progress()))
        )

    def pending_saves(self, now: float | None = None) -> list[PendingSave]:
        """Every queued save of every dataset, in queue order per dataset, with an ETA each.

        A save's rate is its own once it has drawn a few frames, else the dataset's last save's rate;
        a queued save's ETA adds the frames queued before it.
        """
        now = time.time() if now is None else now
        out = []
        for name, rec in list(self._recorders.items()):
            ahead = 0.0  # frames still to save before (and including) this one
            rate = None
            for p in rec.progress():
                rate = p.rate(now) or rate or rec.last_rate
                ahead += p.frames_total - p.frames_done
                eta = ahead / rate if rate else None
                out.append(
                    PendingSave(
                        name, p.source, p.instruction, p.frames_done, p.frames_total, p.started_at is not None, eta
                    )
                )
        return out

    # -- episodes ----------------------------------------------------------------------------------

    def start(self, meta: EpisodeMeta, schema) -> None:
        if self.active is not None:
            raise AppError(f"already recording into {self.active.dataset!r}; stop or discard first")
        rec = self.recorder(meta.dataset, schema)
        rec.start_episode(meta.instruction)
        # The save renders this scene: have the workers build it while the operator records.
        self.saver.warm_up(_scene(meta.spec, rec.schema))
        self.active = meta
        self._started_at = time.time()
        self._frames = 0
        self._last_dataset = meta.dataset

    @property
    def frames(self) -> int:
        return self._frames if self.active is not None else 0

    def add(self, frame) -> None:
        """Called by the control thread once per tick while recording."""
        if self.active is None:
            return
        self._recorders[self.active.dataset].add_frame(frame)
        self._frames += 1

    def take(self, rubric: list[dict], progress: float, success: bool) -> StoppedEpisode:
        """Stopping, step 1 of 3 (the control thread: this costs no tick): mark where the episode ends.
        It goes on recording until :meth:`queue_save` (any thread) has stored it and :meth:`end` (the
        control thread) ends it; the save record's future then yields a ``SavedEpisode``."""
        from collection.annotations import EpisodeAnnotation, RubricMark

        meta = self._require_active()
        if self._frames == 0:
            raise AppError("no frames recorded yet; let the episode run for at least one tick, or discard it")
        if self._stopping:
            raise AppError("this episode is already being stopped")
        ann = EpisodeAnnotation(
            task=meta.spec.task,
            robot=meta.spec.robot,
            source=meta.source,
            instruction=meta.instruction,
            seed=meta.spec.seed,
            paraphrases=meta.paraphrases,
            rubric=tuple(RubricMark(r["key"], float(r["points"]), int(r["frame"]), float(r["time"])) for r in rubric),
            progress=float(progress),
            success=bool(success),
        )
        self._stopping = True
        return StoppedEpisode(meta, ann, self._frames)

    def queue_save(self, stopped: StoppedEpisode) -> SaveRecord:
        """Store the taken episode's frames on disk and queue its save; on failure it is still recording."""
        meta = stopped.meta
        rec = self._recorders[meta.dataset]
        scene = _scene(meta.spec, rec.schema)
        try:
            future = rec.save_episode_async(
                stopped.annotation,
                scene,
                context={"spec": dataclasses.asdict(meta.spec), "scene": dataclasses.asdict(scene)},
                first=stopped.frames,
            )
        except BaseException:
            self._stopping = False  # still recording: it can be stopped again
            raise
        record = SaveRecord(meta.dataset, future)
        self.saves.append(record)
        return record

    def end(self, stopped: StoppedEpisode) -> None:
        """Drop the frames recorded after the stop (the control thread); the stored episode is saving."""
        if self.active is stopped.meta:
            self._recorders[stopped.meta.dataset].discard_episode()
            self.active = None
        self._stopping = False

    def discard(self) -> int:
        meta = self._require_active()
        if self._stopping:
            raise AppError(
                "this episode is being stopped (its frames are being stored for saving); try again in a moment"
            )
        n = self._recorders[meta.dataset].discard_episode()
        self.active = None
        return n

    def _require_active(self) -> EpisodeMeta:
        if self.active is None:
            raise AppError("not recording; press 'Start recording' first")
        return self.active

    # -- status --------------------------------------------------------------------------------------

    def status(self) -> RecordingStatus:
        saving = sum(1 for s in self.saves if s.state == "saving")
        saved = sum(1 for s in self.saves if s.state == "saved")
        failed = [s for s in self.saves if s.state == "failed"]
        rec = self._recorders.get(self._last_dataset) if self._last_dataset else None
        return RecordingStatus(
            recording=self.active is not None,
            dataset=self.active.dataset if self.active else self._last_dataset,
            frames=self._frames if self.active else 0,
            elapsed_s=time.time() - self._started_at if self.active else 0.0,
            saving=saving,
            saved_this_session=saved,
            last_error=str(failed[-1].future.exception()) if failed else None,
            episodes_in_dataset=rec.num_episodes if rec is not None else None,
            notices=tuple(self.notices),
        )

    def saving(self) -> bool:
        """Whether any save (of this session or resumed) is queued or running."""
        return any(s.state == "saving" for s in self.saves)

    def wait(self, timeout: float | None = None) -> list:
        """Block until every queued save finished; returns the ``SavedEpisode``s (raises the first failure)."""
        out = []
        for s in list(self.saves):
            out.append(s.future.result(timeout=timeout))
        return out

    def close(self) -> None:
        """Finish every queued save (they are on disk: a kill instead only defers them), then stop."""
        with self._lock:
            self._recorders.clear()
        self.saver.close()  # closes every dataset open in it, each after its saves
        self.active = None
