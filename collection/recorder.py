"""Record episodes into a LeRobot v3 dataset (through lerobot's own writer) plus one MCAP per episode.

Usage::

    rec = Recorder(root, schema)            # creates the dataset, or resumes it (schema must match)
    rec.start_episode(instruction.goal)
    rec.add_frame(RecordedFrame(...))       # per control tick; images may be None (rendered at save)
    rec.save_episode(annotation)            # or save_episode_async(...) -> Future, or discard_episode()
    rec.close()

Durability: frames stay in memory while an episode is recorded. Handing it to the save queue first
writes it to ``.wall_pending/`` (``collection.pending``), so a stopped episode survives a kill while
it waits for its turn: the next recorder to open the dataset saves what is pending, in hand-over
order, before anything new (``render_pending`` draws their images; without it, those that need
rendering stay listed in ``pending()`` until ``resume_pending`` is called). Every saved episode is sealed —
``finalize()`` closes lerobot's parquet writers (their footers are only written on close) and the
next episode goes to new data/video/metadata files, exactly as when lerobot resumes a dataset.
So a process killed while recording loses only the episode in progress, and a kill inside a save
is undone on the next open by ``collection.journal`` (the episode stays pending and is saved again).

Threads: every lerobot call happens on one worker thread that runs the saves in order, so the
caller can record the next episode while the previous one encodes. The ``render`` callback of a
save runs on that worker thread; one with a ``render_many(states)`` method (e.g.
``collection.render_pool.PooledRenderer``) is given all of an episode's missing frames at once, so
it can draw them in parallel; the next queued save's stream is started as soon as the current one
has fed its last frame, so the workers draw through the ~3 s its metadata and sealing take. Videos
are encoded while frames are added (lerobot's ``streaming_encoding``: no PNG round trip), one
encoder thread per camera, and the MCAP file's camera topics are those videos' own H.264 frames
(``collection.video_frames``), not a second encoding; ``progress()`` reports each queued save's
frames done, for progress bars and ETAs.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import fcntl
import json
import logging
import shutil
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from collection import journal
from collection.annotations import ANNOTATIONS_PATH, LOCK_PATH, Annotations, EpisodeAnnotation
from collection.encoding import DEFAULT_CODEC, check_codec, quiet_encoders, tune_lerobot_saving
from collection.episode_buffer import EpisodeBuffer, RecordsEpisodes
from collection.errors import CollectionError
from collection.features import ACTION, CURRENT_KEYS, STATE, DatasetSchema, FeatureKeys, image_key, keys_of
from collection.frame import RecordedFrame
from collection.mcap_writer import episode_mcap, write_episode_mcap
from collection.names import safe_child
from collection.pending import PENDING_DIR, PendingEpisode, PendingStore
from collection.video_frames import annexb_frames, mcap_video_format

INFO_PATH = "meta/info.json"
MCAP_DIR = "mcap"
# What an empty dataset skeleton (created, never saved to) may hold; it is rebuilt on open.
_SKELETON = {"meta/info.json", "meta/stats.json", "meta/tasks.parquet", ANNOTATIONS_PATH, LOCK_PATH}
# Frames buffered per camera ahead of its encoder thread; the recorder waits rather than let lerobot
# drop frames when an encoder falls behind (~150 KB a frame at 224²).
ENCODER_QUEUE = 64

Renderer = Callable[[np.ndarray], dict[str, np.ndarray]]  # physics state (P,) -> camera -> (H, W, 3)
PendingRenderer = Callable[[PendingEpisode], Renderer | None]  # None: cannot draw that one (yet)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SavedEpisode:
    index: int
    num_frames: int
    files: tuple[str, ...]  # paths relative to the dataset root
    seconds: float  # wall time the save took
    annotation: EpisodeAnnotation


@dataclass(frozen=True)
class SaveProgress:
    """One queued save: ``started_at`` (``time.time()``) is None while it waits for its turn."""

    source: str  # its pending-episode name
    instruction: str
    frames_total: int
    frames_done: int = 0
    started_at: float | None = None

    @property
    def fraction(self) -> float:
        return self.frames_done / self.frames_total if self.frames_total else 0.0

    def rate(self, now: float | None = None) -> float | None:
        """Frames per second so far (None before enough frames to tell)."""
        if self.started_at is None or self.frames_done < 2:
            return None
        elapsed = (time.time() if now is None else now) - self.started_at
        return self.frames_done / elapsed if elapsed > 0 else None


def mcap_path(episode_index: int) -> str:
    return f"{MCAP_DIR}/episode_{episode_index:06d}.mcap"


class _Episode:
    def __init__(self, instruction: str):
        self.instruction = instruction
        self.frames: list[RecordedFrame] = []


class Recorder(RecordsEpisodes):
    """Appends episodes to the dataset at ``root``; see the module docstring."""

    def __init__(
        self,
        root: str | Path,
        schema: DatasetSchema,
        *,
        vcodec: str = DEFAULT_CODEC,
        write_mcap: bool = True,
        jpeg_quality: int = 90,
        encoder_threads: int | None = 1,
        render_pending: PendingRenderer | None = None,
    ):
        self.root = Path(root).resolve()
        self._lock = _lock_dataset(self.root)
        self.schema = schema
        self.repo_id = f"local/{self.root.name}"
        self.vcodec = check_codec(vcodec)
        self.write_mcap = write_mcap
        self.jpeg_quality = jpeg_quality
        # Threads per camera encoder: the cameras already encode in parallel, one thread each, and
        # more threads per 224² video only add synchronisation (None: the codec decides).
        self.encoder_threads = encoder_threads
        self.keys: FeatureKeys = CURRENT_KEYS  # the dataset's layout; an older dataset keeps its own
        quiet_encoders()
        tune_lerobot_saving()
        self._store = PendingStore(self.root)
        self._buffer = EpisodeBuffer(schema)
        try:
            self.recovered = self._recover()
            self._ds = self._open_lerobot()
            self._store.move_back()
            waiting, problems = self._store.scan(self._checked)
        except BaseException:
            self._lock.close()
            raise
        for problem in problems:
            log.warning("%s", problem)
        self.pending_problems: tuple[str, ...] = tuple(problems)  # pending files moved aside on open
        self._waiting: list[PendingEpisode] = waiting  # on disk, not queued by this recorder
        self._saved = self._ds.meta.total_episodes
        self._worker = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="wall-save")
        self._pending: list[concurrent.futures.Future] = []
        self._sources: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # queued save -> its source
        self._progress: dict[str, SaveProgress] = {}  # queued saves in queue order, by source
        self._progress_lock = threading.Lock()  # entries come and go on two threads
        self._drawings: dict[str, _Drawing] = {}  # queued saves' images to draw, by source
        self.last_rate: float | None = None  # frames/s of the last finished save
        # Saves of episodes an earlier process had stopped, queued before any new one.
        self.resumed: list[concurrent.futures.Future[SavedEpisode]] = self.resume_pending(render_pending)

    @classmethod
    def open(cls, data_dir: str | Path, name: str, schema: DatasetSchema, **kwargs) -> Recorder:
        """The dataset ``name`` under ``data_dir``; ``name`` is checked so it cannot escape it."""
        return cls(safe_child(data_dir, name, "dataset name"), schema, **kwargs)

    # -- opening ---------------------------------------------------------------------------------

    @property
    def annotations(self) -> Annotations:
        """The dataset's annotations as on disk now (edit them with ``Annotations.edit(root)``)."""
        return Annotations.load(self.root)

    def _recover(self) -> str | None:
        if not (self.root / journal.JOURNAL_DIR).exists():
            return None
        annotations = Annotations.load(self.root)
        record = journal.read(self.root)
        if record and record.get("source") and record["episode_index"] in annotations:
            self._store.remove(record["source"])  # killed between the commit and this cleanup
        return journal.recover(self.root, lambda i: i in annotations)

    def _open_lerobot(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        info_path = self.root / INFO_PATH
        streaming = {
            "vcodec": self.vcodec,
            "streaming_encoding": True,
            "encoder_queue_maxsize": ENCODER_QUEUE,
            "encoder_threads": self.encoder_threads,
        }
        if info_path.is_file():
            info = json.loads(info_path.read_text())
            self.keys = keys_of(info.get("features", {}))
            problems = self.schema.mismatches(info)
            if problems:
                raise CollectionError(
                    f"dataset at {self.root} does not match this recorder:\n  " + "\n  ".join(problems)
                )
            if info.get("total_episodes", 0) > 0:
                self._check_annotations(info["total_episodes"])
                return LeRobotDataset(self.repo_id, root=self.root, **streaming)
            # lerobot cannot load a dataset without episodes; rebuild the empty skeleton.
            self._remove_skeleton()
        elif self.root.exists():
            if not self.root.is_dir() or any(self.root.iterdir()):
                raise CollectionError(f"{self.root} exists and is not a LeRobot dataset (no {INFO_PATH})")
            self.root.rmdir()  # LeRobotDataset.create insists on making the folder itself
        self.keys = CURRENT_KEYS
        return LeRobotDataset.create(
            self.repo_id,
            fps=self.schema.fps,
            features=self.schema.features(self.keys),
            root=self.root,
            robot_type=self.schema.robot,
            use_videos=True,
            **streaming,
        )

    def _check_annotations(self, total_episodes: int) -> None:
        stray = [i for i in Annotations.load(self.root).indices() if i >= total_episodes]
        if stray:
            raise CollectionError(
                f"{self.root / ANNOTATIONS_PATH} annotates episodes {stray} that the dataset "
                f"({total_episodes} episodes) does not hold"
            )

    def _remove_skeleton(self) -> None:
        files = {p.relative_to(self.root).as_posix() for p in self.root.rglob("*") if p.is_file()}
        extra = sorted(f for f in files - _SKELETON if not f.startswith(PENDING_DIR + "/"))
        if extra or len(Annotations.load(self.root)):
            raise CollectionError(
                f"{self.root} holds no episodes but other files ({extra[:5]}); refusing to overwrite it"
            )
        self._store.move_out()  # episodes stopped before the first save; back after the rebuild
        shutil.rmtree(self.root)

    # -- recording -------------------------------------------------------------------------------

    @property
    def num_episodes(self) -> int:
        """Episodes saved so far (saves still running are not counted); safe from any thread."""
        return self._saved

    def _checked(self, f: RecordedFrame) -> RecordedFrame:
        return self._buffer.check(f)

    # -- saving ----------------------------------------------------------------------------------

    def save_episode(self, annotation: EpisodeAnnotation, render: Renderer | None = None) -> SavedEpisode:
        """Save the episode in progress and wait for it; see :meth:`save_episode_async`."""
        return self.save_episode_async(annotation, render).result()

    def save_episode_async(
        self,
        annotation: EpisodeAnnotation,
        render: Renderer | None = None,
        *,
        context: dict | None = None,
        first: int | None = None,
    ) -> concurrent.futures.Future[SavedEpisode]:
        """Store the episode in progress on disk, hand it to the save worker and return.

        ``annotation.episode_index``, ``num_frames`` and ``mcap`` are filled in by the save. Frames
        recorded without images are rendered with ``render(physics_state)`` on the worker thread.
        ``context`` (JSON) is kept with the stored episode and handed back as ``PendingEpisode.context``
        if a later process has to finish the save, e.g. to rebuild the renderer.

        ``first=n`` saves the episode's first ``n`` frames and leaves it in progress: a control loop
        goes on adding frames while another thread stores these (~0.1 s a recorded minute), then
        discards it; if storing fails, the episode is still being recorded, with no frame missing.
        """
        source, instruction, frames = self._buffer.store(
            self._store,
            annotation,
            context or {},
            first,
            undrawable=None if render is not None else "pass render=... to draw them from physics state",
        )
        episode = _Episode(instruction)
        episode.frames = frames
        drawing = _Drawing(render, episode.frames)
        with self._progress_lock:
            self._drawings[source] = drawing
        return self._submit(
            source, episode.instruction, len(episode.frames), self._save, episode, annotation, drawing, source
        )

    def queue_stored(self, name: str, render: Renderer | None = None) -> concurrent.futures.Future[SavedEpisode]:
        """Queue the save of pending episode ``name``, which another process wrote to this dataset's
        pending folder (``collection.save_process``: the studio records, this process saves)."""
        entry = self._store.entry(name, self._checked)
        if entry.needs_render and render is None:
            raise CollectionError(f"pending episode {name} has frames without images; pass render=... to draw them")
        return self._submit(entry.name, entry.instruction, entry.num_frames, self._save_pending, entry, render)

    def source_of(self, future: concurrent.futures.Future) -> str | None:
        """The pending-episode name of a queued save (one of ``resumed``, or a ``save_episode_async`` result)."""
        return self._sources.get(future)

    def pending(self) -> tuple[PendingEpisode, ...]:
        """Episodes an earlier process stopped that this recorder has not queued (they need a renderer)."""
        return tuple(self._waiting)

    def resume_pending(
        self, render_for: PendingRenderer | None = None
    ) -> list[concurrent.futures.Future[SavedEpisode]]:
        """Queue the saves of :meth:`pending` episodes, oldest first, stopping at the first that needs
        rendering and gets no renderer from ``render_for`` (so the dataset keeps the hand-over order)."""
        out = []
        while self._waiting:
            entry = self._waiting[0]
            render = render_for(entry) if render_for is not None else None
            if entry.needs_render and render is None:
                break
            self._waiting.pop(0)
            out.append(self._submit(entry.name, entry.instruction, entry.num_frames, self._save_pending, entry, render))
        return out

    def progress(self) -> tuple[SaveProgress, ...]:
        """Every queued save, the running one first; safe from any thread."""
        with self._progress_lock:
            return tuple(self._progress.values())

    def _submit(self, source: str, instruction: str, frames: int, fn, *args) -> concurrent.futures.Future[SavedEpisode]:
        with self._progress_lock:
            self._progress[source] = SaveProgress(source, instruction, frames)

        def run():
            self._progress[source] = replace(self._progress[source], started_at=time.time())
            try:
                return fn(*args)
            finally:
                with self._progress_lock:
                    done = self._progress.pop(source)
                    drawing = self._drawings.pop(source, None)
                if drawing is not None:
                    drawing.close()
                rate = done.rate()
                if rate is not None and done.frames_done == done.frames_total:
                    self.last_rate = rate

        future = self._worker.submit(run)
        self._sources[future] = source
        self._pending = [f for f in self._pending if not f.done()] + [future]
        return future

    def wait(self) -> None:
        """Block until every queued save has finished (re-raising the first failure)."""
        pending, self._pending = self._pending, []
        for f in pending:
            f.result()

    def _save_pending(self, entry: PendingEpisode, render: Renderer | None) -> SavedEpisode:
        episode = _Episode(entry.instruction)
        episode.frames = self._store.load_frames(entry.name, self._checked)
        drawing = _Drawing(render, episode.frames)
        try:
            return self._save(episode, entry.annotation, drawing, entry.name)
        finally:
            drawing.close()

    def _save(self, episode: _Episode, annotation: EpisodeAnnotation, drawing: _Drawing, source: str) -> SavedEpisode:
        """Save one episode; on failure it is rolled back and its pending file kept for the next open."""
        t0 = time.perf_counter()
        index = self._ds.meta.total_episodes
        journal.begin(self.root, index, source)
        try:
            self._write_frames(index, episode, annotation, drawing, source)
            self._ds.save_episode()
            _check_no_dropped_frames(self._ds)
            _seal(self._ds)
            if self._mcap_from_video:
                self._write_video_mcap(index, episode, annotation)
            files = self._episode_files(index)
            ann = replace(
                annotation,
                episode_index=index,
                num_frames=len(episode.frames),
                mcap=mcap_path(index) if self.write_mcap else None,
            )
            with Annotations.edit(self.root) as annotations:
                annotations.set(ann)  # saved on exit: the commit point
        except BaseException as e:
            self._ds.clear_episode_buffer()
            journal.recover(self.root, lambda i: False)
            self._ds = self._open_lerobot()
            raise CollectionError(
                f"saving episode {index} failed and was rolled back (its frames stay in "
                f"{self._store.dir}/{source}.npz and are saved again when the dataset is next opened): {e}"
            ) from e
        self._store.remove(source)  # before the journal goes, so a kill here cannot save it twice
        journal.commit(self.root)
        self._saved = index + 1
        seconds = time.perf_counter() - t0
        n = len(episode.frames)
        log.info(
            "%s: saved episode %d (%d frames in %.1f s, %.1f frames/s)", self.root.name, index, n, seconds, n / seconds
        )
        return SavedEpisode(index, n, tuple(files), seconds, ann)

    def _write_frames(
        self, index: int, episode: _Episode, annotation: EpisodeAnnotation, drawing: _Drawing, source: str
    ) -> None:
        """One pass over the frames: render what is missing, feed lerobot (which encodes the videos
        as frames arrive) and, unless its cameras come from those videos once sealed
        (:meth:`_write_video_mcap`), the MCAP file; then start drawing the next queued save's frames.

        Rendered images are dropped after use, so an episode recorded without images never holds
        all of them in memory at once.
        """
        mcap = (
            episode_mcap(
                self.root / mcap_path(index),
                self.schema,
                episode.instruction,
                _mcap_metadata(annotation, index),
                self.jpeg_quality,
            )
            if self.write_mcap and not self._mcap_from_video
            else contextlib.nullcontext(None)
        )
        mask = self.schema.dof_mask_array()
        keys = self.keys
        progress = self._progress.get(source)
        with mcap as write_mcap:
            for k, (f, images) in enumerate(zip(episode.frames, self._images(drawing, episode.frames), strict=True)):
                row = {image_key(cam): images[cam] for cam in self.schema.cameras}
                row.update(
                    {
                        STATE: f.state,
                        ACTION: f.action,
                        keys.physics_state: f.physics_state,
                        keys.dof_mask: mask,
                        keys.joint_targets: f.joint_targets,
                        "task": episode.instruction,
                    }
                )
                _wait_for_encoders(self._ds)
                self._ds.add_frame(row)
                if write_mcap is not None:
                    write_mcap(replace(f, images=images))
                if progress is not None:
                    progress = self._progress[source] = replace(progress, frames_done=k + 1)
        self._start_next_drawing(source)

    @property
    def _mcap_from_video(self) -> bool:
        return self.write_mcap and mcap_video_format(self.vcodec) is not None

    def _write_video_mcap(self, index: int, episode: _Episode, annotation: EpisodeAnnotation) -> None:
        """The episode's MCAP file, its camera topics from the videos just sealed (no second encoding)."""
        meta = self._ds.meta
        last = meta.episodes[-1]
        video = {}
        for cam in self.schema.cameras:
            key = image_key(cam)
            span = (last[f"videos/{key}/from_timestamp"], last[f"videos/{key}/to_timestamp"])
            video[cam] = annexb_frames(self.root / _video_file(meta, last, key), *span, meta.fps)
        write_episode_mcap(
            self.root / mcap_path(index),
            episode.frames,
            self.schema,
            episode.instruction,
            _mcap_metadata(annotation, index),
            video=video,
            video_format=mcap_video_format(self.vcodec),
        )

    def _start_next_drawing(self, source: str) -> None:
        """Let the render workers start on the save queued after ``source`` while this one writes its
        metadata (~3 s in which they would otherwise idle). A failure here shows in that save."""
        with self._progress_lock:
            order = list(self._progress)
            after = order[order.index(source) + 1 :] if source in order else []
            drawing = self._drawings.get(after[0]) if after else None
        if drawing is not None:
            try:
                drawing.start()
            except Exception as e:  # noqa: BLE001 - that save starts its drawing again and reports it
                log.warning("could not start drawing the next episode early: %r", e)

    def _images(self, drawing: _Drawing, frames: list[RecordedFrame]):
        """Each frame's images, in order: recorded ones as they are, missing ones drawn."""
        drawn = drawing.stream()
        for k, f in enumerate(frames):
            if f.images is not None:
                yield f.images
                continue
            try:
                images = next(drawn) if drawn is not None else drawing.render(f.physics_state)
            except Exception as e:
                raise CollectionError(f"rendering frame {k} from its physics state failed: {e!r}") from e
            yield self._buffer.check_images(images)

    def _episode_files(self, index: int) -> list[str]:
        from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

        meta = self._ds.meta
        last = meta.episodes[-1]
        if last["episode_index"] != index:
            raise CollectionError(f"lerobot's last episode is {last['episode_index']}, expected {index}")
        files = [meta.data_path.format(chunk_index=last["data/chunk_index"], file_index=last["data/file_index"])]
        files += [_video_file(meta, last, key) for key in meta.video_keys]
        files.append(
            DEFAULT_EPISODES_PATH.format(
                chunk_index=last["meta/episodes/chunk_index"], file_index=last["meta/episodes/file_index"]
            )
        )
        if self.write_mcap:
            files.append(mcap_path(index))
        return files + [ANNOTATIONS_PATH]

    # -- closing ---------------------------------------------------------------------------------

    def close(self) -> None:
        """Wait for queued saves, then release the worker. The episode in progress is discarded;
        pending episodes not queued stay on disk for the next recorder."""
        try:
            self.wait()
        finally:
            self._worker.shutdown(wait=True)
            self._buffer.discard()
            self._lock.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Drawing:
    """The images one save must draw from physics states: through ``render.render_many`` when the
    renderer has it (one stream for all of the episode's missing frames, which ``start()`` may open
    before the save reaches them), else ``render(state)`` frame by frame."""

    def __init__(self, render: Renderer | None, frames: list[RecordedFrame]) -> None:
        self.render = render
        self._states = [f.physics_state for f in frames if f.images is None]
        self._many = getattr(render, "render_many", None) if self._states else None
        self._stream = None

    def start(self) -> None:
        if self._stream is None and self._many is not None:
            self._stream = self._many(np.stack(self._states))
            start = getattr(self._stream, "start", None)
            if start is not None:
                start()

    def stream(self):
        """An iterator over the drawn frames, or None when they are drawn one by one."""
        self.start()
        return None if self._stream is None else iter(self._stream)

    def close(self) -> None:
        close = getattr(self._stream, "close", None)
        if close is not None:
            close()


def _lock_dataset(root: Path):
    """Hold an exclusive lock on ``root`` for a recorder's lifetime (the OS drops it if we die).

    The lock file sits beside the dataset folder because ``LeRobotDataset.create`` insists on
    creating that folder itself.
    """
    root.parent.mkdir(parents=True, exist_ok=True)
    fh = open(root.parent / f".{root.name}.recorder.lock", "a+")  # noqa: SIM115 - held until close()
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise CollectionError(f"dataset {root} is already open in another recorder; close that one first") from None
    return fh


def _video_file(meta, episode: dict, key: str) -> str:
    """The video file (relative to the dataset root) that holds camera ``key`` of ``episode``, a row of
    lerobot's episode metadata."""
    chunk, file = episode[f"videos/{key}/chunk_index"], episode[f"videos/{key}/file_index"]
    return meta.video_path.format(video_key=key, chunk_index=chunk, file_index=file)


def _mcap_metadata(annotation: EpisodeAnnotation, index: int) -> dict[str, str]:
    return {"task": annotation.task, "source": annotation.source, "episode_index": str(index)}


def _encoder_queues(ds) -> list[tuple[object, object]]:
    """(frame queue, encoder thread) per camera of lerobot's streaming encoder (private attributes of
    lerobot 0.4.4; empty if they are not there, and then ``_check_no_dropped_frames`` still guards)."""
    enc = getattr(ds, "_streaming_encoder", None)
    queues = getattr(enc, "_frame_queues", None) or {}
    threads = getattr(enc, "_threads", None) or {}
    return [(q, threads.get(key)) for key, q in queues.items()]


def _wait_for_encoders(ds) -> None:
    """Block while an encoder's queue is full: lerobot drops a frame it cannot queue within 0.1 s,
    which here would only mean waiting for the encoder, never losing a frame."""
    for q, thread in _encoder_queues(ds):
        while q.full() and (thread is None or thread.is_alive()):
            time.sleep(0.002)


def _check_no_dropped_frames(ds) -> None:
    enc = getattr(ds, "_streaming_encoder", None)
    dropped = {k: n for k, n in (getattr(enc, "_dropped_frames", None) or {}).items() if n}
    if dropped:
        raise CollectionError(f"video encoders dropped frames {dropped}; the videos would not match the data")


def _seal(ds) -> None:
    """Make the episode just saved durable and leave ``ds`` ready to append in new files.

    lerobot keeps its parquet writers open across episodes and writes their footers only in
    ``finalize()``; a kill before that leaves every episode of the open file unreadable. After
    ``finalize()`` we put the object in the state ``LeRobotDataset(repo_id, root)`` starts a
    resumed recording from (no latest episode, episode metadata reloaded), so the next episode opens
    new data, episode-metadata and video files instead of overwriting or re-muxing these ones.
    Reloading the whole dataset instead would copy all frames into the ``datasets`` cache on every
    episode.
    """
    ds.finalize()
    old = ds.meta.episodes
    ds.meta.episodes = _episodes_file_of(ds.root, ds.meta.latest_episode)
    ds.latest_episode = None
    ds.meta.latest_episode = None
    _drop_cache(old, ds.meta.episodes)


def _episodes_file_of(root: Path, latest: dict):
    """The episode metadata of the ``meta/episodes`` file that holds ``latest``, the episode just sealed.

    Where a resumed recording starts from, lerobot's writer reads only the last episode's row (its
    file indices and end frame), and this object is only ever written through. lerobot's
    ``load_episodes`` reads every file, one per sealed episode, into a new ``datasets`` cache: that
    grows with the dataset (0.5 s at 5 episodes, 1.2 s at 50) on every save. Even one file through
    ``datasets.Dataset.from_parquet`` took ~0.5 s (a builder, a cache folder, and features for the
    hundreds of ``stats/`` columns, which are then dropped), so the columns kept are read with
    pyarrow into an in-memory table: no cache, ~20x less time.
    """
    import datasets
    import pyarrow.parquet as pq
    from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

    path = root / DEFAULT_EPISODES_PATH.format(
        chunk_index=latest["meta/episodes/chunk_index"][0], file_index=latest["meta/episodes/file_index"][0]
    )
    file = pq.ParquetFile(path)  # one open: the schema is in the footer it reads anyway
    return datasets.Dataset(file.read(columns=[n for n in file.schema_arrow.names if not n.startswith("stats/")]))


def _drop_cache(old, new) -> None:
    """Delete the ``datasets`` cache of a superseded episode index (one is made per saved episode).

    The whole builder folder goes, not just the ``.arrow`` file: ``datasets`` treats a folder whose
    ``dataset_info.json`` survives as already prepared and would fail to load it again.
    """
    import datasets

    if old is None:
        return
    cache_root = Path(datasets.config.HF_DATASETS_CACHE).resolve()
    keep = {Path(f["filename"]).resolve().parent for f in new.cache_files}
    for folder in {Path(f["filename"]).resolve().parent for f in old.cache_files} - keep:
        if cache_root not in folder.parents:
            continue  # not a folder the datasets cache owns
        shutil.rmtree(folder, ignore_errors=True)
        for lock in folder.parent.glob(f"{folder.name}*.lock"):
            lock.unlink(missing_ok=True)
