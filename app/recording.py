"""Episode recording for the studio: one ``collection.Recorder`` per dataset, saves in the background.

The control thread only appends small frames (state, action, full physics state); camera images are
drawn later, on the recorder's save thread, from each frame's physics state by a render twin. So a
save — rendering, video encoding, MCAP — never costs the control loop a tick, and the next episode
can start while the previous one is still being written.

A stopped episode is on disk (``collection.pending``) before ``stop`` returns, with its ``EnvSpec``
as context; when a later studio opens that dataset, the twin renderer rebuilt from the spec draws
the images and the recorder saves the episode before any new one.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.errors import AppError
from app.priority import SAVE_NICE, lower_once
from app.render_twin import EnvSpec, RenderTwin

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


class _TwinRenderer:
    """The render callback for one recorder's saves, on a render thread of its own.

    MuJoCo's GL contexts are bound to the thread that made them, so the twin lives (and is closed)
    on one private thread whatever thread the recorder calls ``render`` from.
    """

    def __init__(self, size: tuple[int, int], cameras: tuple[str, ...]) -> None:
        self.size = size
        self.cameras = cameras
        self._twin: RenderTwin | None = None
        self._thread = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="wall-rec-render")

    def _render(self, spec: EnvSpec, physics_state: np.ndarray) -> dict[str, np.ndarray]:
        twin = self._twin
        if twin is None or (twin.spec.robot, twin.spec.task) != (spec.robot, spec.task):
            if twin is not None:
                twin.close()
            twin = self._twin = RenderTwin(spec)
        twin.reseed(spec.seed)
        return twin.render(physics_state, self.size, self.cameras)

    def _render_low(self, spec: EnvSpec, physics_state: np.ndarray) -> dict[str, np.ndarray]:
        lower_once(SAVE_NICE)
        return self._render(spec, physics_state)

    def for_episode(self, spec: EnvSpec):
        def render(physics_state: np.ndarray) -> dict[str, np.ndarray]:
            lower_once(SAVE_NICE)  # the recorder's save thread: its encoding must not starve teleop
            return self._thread.submit(self._render_low, spec, physics_state).result()

        return render

    def for_pending(self, pending):
        """The render callback of an episode an earlier process stopped (None if its spec is unusable)."""
        spec = pending.context.get("spec")
        try:
            spec = EnvSpec(**{**spec, "image_size": tuple(spec["image_size"])})
        except (TypeError, KeyError) as e:
            log.warning("pending episode %s has no usable scene spec (%r); it stays pending", pending.name, e)
            return None
        return self.for_episode(spec)

    def close(self) -> None:
        if self._twin is not None:
            self._thread.submit(self._twin.close).result()
            self._twin = None
        self._thread.shutdown(wait=True)


class RecordingController:
    """Start / add / stop / discard episodes; thread-safety is the caller's (the studio holds the loop lock)."""

    def __init__(self, data_dir: Path, vcodec: str = "libsvtav1", write_mcap: bool = True) -> None:
        self.data_dir = Path(data_dir)
        self.vcodec = vcodec
        self.write_mcap = write_mcap
        self._recorders: dict[str, object] = {}
        self._renderers: dict[str, _TwinRenderer] = {}
        self._lock = threading.Lock()
        self.active: EpisodeMeta | None = None
        self._started_at = 0.0
        self._frames = 0
        self.saves: list[SaveRecord] = []
        self._last_dataset: str | None = None
        self.notices: list[str] = []

    # -- datasets ----------------------------------------------------------------------------------

    def recorder(self, name: str, schema):
        """The (cached) recorder of dataset ``name``; creates or resumes it. Schema mismatches raise."""
        from collection.recorder import Recorder

        rec = self._recorders.get(name)
        if rec is not None:
            if rec.schema != schema:
                diff = [f for f in ("robot", "fps", "cameras", "image_size") if getattr(rec.schema, f) != getattr(schema, f)]
                raise AppError(f"dataset {name!r} was recorded with a different setup ({', '.join(diff) or 'state layout'}); "
                               "pick another dataset name")
            return rec
        renderer = _TwinRenderer(tuple(schema.image_size), tuple(schema.cameras))
        try:
            rec = Recorder.open(
                self.data_dir, name, schema, vcodec=self.vcodec, write_mcap=self.write_mcap,
                render_pending=renderer.for_pending,
            )
        except BaseException:
            renderer.close()
            raise
        self._recorders[name] = rec
        self._renderers[name] = renderer
        # Episodes a killed studio had stopped are saved first, and show as saves of this session.
        self.saves.extend(SaveRecord(name, f) for f in rec.resumed)
        self.notices.extend(rec.pending_problems)
        return rec

    def release(self, name: str) -> None:
        """Close dataset ``name``'s recorder so the dataset can be rewritten (episode deletion)."""
        if self.is_busy(name):
            raise AppError(f"dataset {name!r} is being recorded or saved; wait until it is idle")
        rec = self._recorders.pop(name, None)
        renderer = self._renderers.pop(name, None)
        if rec is not None:
            rec.close()
        if renderer is not None:
            renderer.close()

    def is_busy(self, name: str) -> bool:
        """Whether the studio is writing to ``name`` right now (the browser shows it as 'saving')."""
        return (self.active is not None and self.active.dataset == name) or any(
            s.dataset == name and s.state == "saving" for s in self.saves
        )

    # -- episodes ----------------------------------------------------------------------------------

    def start(self, meta: EpisodeMeta, schema) -> None:
        if self.active is not None:
            raise AppError(f"already recording into {self.active.dataset!r}; stop or discard first")
        rec = self.recorder(meta.dataset, schema)
        rec.start_episode(meta.instruction)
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

    def stop(self, rubric: list[dict], progress: float, success: bool) -> SaveRecord:
        """Queue the episode for saving and return at once; the record's future yields a ``SavedEpisode``."""
        from collection.annotations import EpisodeAnnotation, RubricMark

        meta = self._require_active()
        if self._frames == 0:
            raise AppError("no frames recorded yet; let the episode run for at least one tick, or discard it")
        rec = self._recorders[meta.dataset]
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
        future = rec.save_episode_async(
            ann, render=self._renderers[meta.dataset].for_episode(meta.spec),
            context={"spec": dataclasses.asdict(meta.spec)},
        )
        record = SaveRecord(meta.dataset, future)
        self.saves.append(record)
        self.active = None
        return record

    def discard(self) -> int:
        meta = self._require_active()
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

    def wait(self, timeout: float | None = None) -> list:
        """Block until every queued save finished; returns the ``SavedEpisode``s (raises the first failure)."""
        out = []
        for s in list(self.saves):
            out.append(s.future.result(timeout=timeout))
        return out

    def close(self) -> None:
        for rec in self._recorders.values():
            try:
                rec.close()
            except Exception:  # noqa: BLE001 - closing must reach every recorder
                pass
        for renderer in self._renderers.values():
            renderer.close()
        self._recorders.clear()
        self._renderers.clear()
        self.active = None

