"""Save episodes in a process of their own, so a save's Python never runs under the studio's GIL.

The studio's 30 Hz control loop shares its process with the GUI. When lerobot wrote episodes there,
its ``add_frame``, its per-camera encoder threads and the episode table ``datasets`` builds (and
fingerprints) in ``save_episode`` held that process's GIL for tens of milliseconds at a time, and
the loop overran (``benchmarks/save_gil.py`` measures a control loop beside a save in its process
and in a child). So the work is split:

- in the studio, a :class:`RemoteRecorder` per dataset keeps the episode being recorded
  (``collection.episode_buffer``) and hands a stopped one to the dataset's pending folder
  (``collection.pending``), exactly as ``Recorder`` does: that write is the hand-over;
- the save process holds one ``collection.Recorder`` per open dataset (its lock, journal, lerobot
  writer and MCAP files) and the ``RenderPool`` that draws the frames' images (its workers are
  its own children). It runs at the ``nice`` it is given, so the live loop wins the CPU, and in a
  session of its own (:func:`own_session`), so it competes with a browser on the same machine as an
  equal.

The process is a one-worker ``ProcessPoolExecutor`` (spawned; it dies with the studio through
``PR_SET_PDEATHSIG``) whose calls all return at once. A thread here, the one that spawned it, asks
it every ``POLL_S`` for each dataset's progress and the saves that finished, and resolves their
futures. If the process dies, every save in flight fails with a message that says so; their
episodes stay pending, and the next open of the dataset, in a fresh process, saves them.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import threading
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from collection.annotations import EpisodeAnnotation
from collection.episode_buffer import EpisodeBuffer, RecordsEpisodes
from collection.errors import CollectionError
from collection.features import DatasetSchema
from collection.pending import PendingEpisode, PendingStore
from collection.recorder import SavedEpisode, SaveProgress
from collection.render_pool import PooledRenderer, RenderPool, Scene, die_with_parent, shut_down
from sim.env_defaults import freeze_imports

POLL_S = 0.2  # how stale a progress bar may be; each poll costs the studio a few dozen µs

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DatasetStatus:
    """One open dataset, as the save process last reported it."""

    num_episodes: int  # saved so far
    progress: tuple[SaveProgress, ...] = ()  # queued saves, the running one first
    last_rate: float | None = None  # frames/s of the last finished save


def scene_of(pending: PendingEpisode, schema: DatasetSchema) -> Scene | None:
    """The scene that draws a pending episode's images, from the context its recorder stored: a
    ``scene`` (``dataclasses.asdict(Scene)``), or the ``spec`` (robot, task, seed, fps) that studios
    before the save process stored. None if neither is usable (the episode then stays pending)."""
    ctx = pending.context
    try:
        if isinstance(ctx.get("scene"), dict):
            s = ctx["scene"]
            cams = s.get("cameras")
            return Scene(
                str(s["robot"]),
                str(s["task"]),
                int(s["seed"]),
                tuple(s["image_size"]),
                int(s.get("fps", 30)),
                None if cams is None else tuple(cams),
            )
        spec = ctx["spec"]
        return Scene(
            str(spec["robot"]),
            str(spec["task"]),
            int(spec["seed"]),
            tuple(schema.image_size),
            int(spec["fps"]),
            tuple(schema.cameras),
        )
    except (TypeError, KeyError, ValueError) as e:
        log.warning("pending episode %s has no usable scene (%r); it stays pending", pending.name, e)
        return None


class SaveProcess:
    """The studio's handle on its save process; ``open`` a dataset to record into it."""

    def __init__(self, render_workers: int | None = None, nice: int = 0, render_nice: int | None = None) -> None:
        """``nice`` lowers the process (lerobot, the encoders), ``render_nice`` its render workers
        (default: as much); both are counted from this process's priority."""
        self.render_workers = render_workers
        self.nice = nice
        self.render_nice = nice if render_nice is None else render_nice
        self.generation = 0  # bumped by each new process: recorders of an older one are stale
        self.pid: int | None = None
        self._lock = threading.RLock()
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None
        self._stop: threading.Event | None = None
        self._thread: threading.Thread | None = None
        self._closing = False  # no polls while the process finishes its saves
        self._futures: dict[tuple[str, str], concurrent.futures.Future] = {}  # (root, source)
        self._early: dict[tuple[str, str], tuple] = {}  # finished before anyone asked for them
        self._closed: dict[str, concurrent.futures.Future] = {}
        self.status: dict[str, DatasetStatus] = {}  # by dataset root

    # -- the process -----------------------------------------------------------------------------

    def start(self) -> None:
        """Start the process now (it imports lerobot: seconds) rather than on the first ``open``."""
        self._executor_now()

    @property
    def alive(self) -> bool:
        return self._executor is not None

    def _executor_now(self) -> concurrent.futures.ProcessPoolExecutor:
        with self._lock:
            if self._executor is not None:
                return self._executor
            ready: concurrent.futures.Future = concurrent.futures.Future()
            self._stop, self._closing = threading.Event(), False
            self._thread = threading.Thread(
                target=self._run, args=(ready, self._stop), name="wall-save-poll", daemon=True
            )
            self._thread.start()
            self.pid = ready.result()  # raises CollectionError if it did not start
            self.generation += 1
            return self._executor

    def _run(self, ready: concurrent.futures.Future, stop: threading.Event) -> None:
        """Spawn the process (from this thread: PR_SET_PDEATHSIG follows it), then poll it until stopped."""
        executor = None
        try:
            low = _lowered(self.nice)
            executor = concurrent.futures.ProcessPoolExecutor(
                1,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init,
                initargs=(low, max(0, self.render_nice - self.nice), self.render_workers),
            )
            first = executor.submit(os.getpid)  # spawns it, from this thread
            # Lowered from here at once, before it imports anything (the spawn re-imports the main
            # module, then numpy, lerobot, torch: seconds of CPU the live loop needs meanwhile).
            for proc in (getattr(executor, "_processes", None) or {}).values():  # private, CPython 3.9-3.13
                with contextlib.suppress(OSError):
                    os.setpriority(os.PRIO_PROCESS, proc.pid, low)
            pid = first.result()
        except BaseException as e:  # noqa: BLE001 - reported to whoever waits for the start
            if executor is not None:
                shut_down(executor, 1.0)
            ready.set_exception(CollectionError(f"the save process did not start: {e!r}"))
            return
        self._executor = executor
        ready.set_result(pid)
        while not stop.wait(POLL_S):
            if self._closing:
                continue
            try:
                call = executor.submit(_poll)
            except RuntimeError:  # shut down: by close(), _broken() or the interpreter's exit
                return
            try:
                self._apply(call.result())
            except BrokenProcessPool as e:
                self._broken(executor, e)
                return
            except Exception:  # noqa: BLE001 - a bad report must not end the polls
                log.exception("reading the save process's report failed")

    def _call(self, fn, *args):
        """Run ``fn(*args)`` in the process and wait for it (every such call returns at once there)."""
        call, executor = self._submit(fn, *args)
        try:
            return call.result()
        except BrokenProcessPool as e:  # an error of fn itself is raised as it is
            self._broken(executor, e)  # now, not only once the callback runs
            raise CollectionError(f"the save process stopped ({e}); it is restarted on the next dataset opened") from e

    def _send(self, fn, *args) -> concurrent.futures.Future:
        """``fn(*args)`` in the process, without waiting; a failure shows in the returned future."""
        return self._submit(fn, *args)[0]

    def _submit(self, fn, *args) -> tuple[concurrent.futures.Future, concurrent.futures.ProcessPoolExecutor]:
        executor = self._executor_now()
        try:
            call = executor.submit(fn, *args)
        except (BrokenProcessPool, RuntimeError) as e:  # RuntimeError: shut down meanwhile
            self._broken(executor, e)
            call = concurrent.futures.Future()
            call.set_exception(BrokenProcessPool(str(e)))
            return call, executor

        def died(c: concurrent.futures.Future) -> None:  # before the caller's callbacks: they see it failed
            if not c.cancelled() and isinstance(c.exception(), BrokenProcessPool):
                self._broken(executor, c.exception())

        call.add_done_callback(died)
        return call, executor

    def _broken(self, executor, error: BaseException) -> None:
        """The process died: fail what waits on it; the next call starts a new one."""
        with self._lock:
            if self._executor is not executor:
                return
            self._executor = None
            self._stop.set()
            futures, self._futures = self._futures, {}
            closed, self._closed = self._closed, {}
            # No save runs any more; the counts stay what they were until a new process reopens.
            self.status = {root: DatasetStatus(st.num_episodes) for root, st in self.status.items()}
        shut_down(executor)
        why = f"the save process died ({error!r})"
        for (root, source), f in futures.items():
            _fail(
                f,
                f"{why}; episode {source} stays in {Path(root).name}/.wall_pending and is saved when the dataset is next opened",
            )
        for f in closed.values():
            _fail(f, why)
        log.error("%s", why)

    def _apply(self, report: dict) -> None:
        with self._lock:
            self.status = report["datasets"]
            done = []
            for root, source, saved, error in report["finished"]:
                f = self._futures.pop((root, source), None)
                if f is None:
                    self._early[(root, source)] = (saved, error)
                else:
                    done.append((f, root, saved, error))
            closed = [(self._closed.pop(root, None), error) for root, error in report["closed"]]
        for f, root, saved, error in done:
            _settle(f, root, saved, error)
        for f, error in closed:
            if f is not None:
                _settle(f, "", True, error)

    def _future(self, root: str, source: str) -> concurrent.futures.Future:
        """The future of a queued save: resolved by the poll that reports it finished."""
        f: concurrent.futures.Future = concurrent.futures.Future()
        with self._lock:
            early = self._early.pop((root, source), None)
            if early is None:
                self._futures[(root, source)] = f
        if early is not None:
            _settle(f, root, *early)
        return f

    # -- datasets --------------------------------------------------------------------------------

    def open(self, root: str | Path, schema: DatasetSchema, **recorder_kwargs) -> RemoteRecorder:
        """Open (create or resume) the dataset at ``root`` in the process; its pending episodes are
        queued for saving at once. ``recorder_kwargs`` go to ``collection.Recorder``."""
        root = str(Path(root).resolve())
        opened = self._call(_open, root, schema, recorder_kwargs)
        with self._lock:
            self.status[root] = opened["status"]
        return RemoteRecorder(self, root, schema, opened)

    def warm_up(self, scene: Scene) -> None:
        """Have the render workers build ``scene`` now (an episode of it is being recorded)."""
        self._send(_warm, scene)

    def close(self, timeout: float = 10.0) -> None:
        """Finish every queued save (they are pending on disk: a kill instead only defers them), then
        stop the process; one not gone ``timeout`` s after that is killed."""
        with self._lock:
            executor, stop, thread = self._executor, self._stop, self._thread
            if executor is None:
                return
            self._closing = True
        try:
            self._apply(executor.submit(_shutdown).result())
        except BrokenProcessPool as e:
            self._broken(executor, e)
        except RuntimeError as e:  # shut down meanwhile (_broken), or the interpreter is exiting
            log.warning("the save process was stopped before its saves finished (%s); they stay pending", e)
        finally:
            with self._lock:
                if self._executor is executor:
                    self._executor = None
            shut_down(executor, timeout)
            stop.set()  # the poll thread ends last: its end would SIGKILL the process
            thread.join(timeout)


class RemoteRecorder(RecordsEpisodes):
    """A dataset open in the save process: records here, saves there. The part of ``Recorder``'s
    API the studio uses; a save is given the ``Scene`` that draws its images, not a renderer."""

    def __init__(self, proc: SaveProcess, root: str, schema: DatasetSchema, opened: dict) -> None:
        self._proc = proc
        self._generation = proc.generation
        self._key = root
        self.root = Path(root)
        self.schema = schema
        self._buffer = EpisodeBuffer(schema)
        self._store = PendingStore(self.root)
        self._closed = False
        self.pending_problems: tuple[str, ...] = tuple(opened["problems"])
        self.resumed: list[concurrent.futures.Future[SavedEpisode]] = [
            proc._future(root, source) for source in opened["resumed"]
        ]

    @property
    def usable(self) -> bool:
        """False once closed, or once the process that opened it died (open the dataset again)."""
        return not self._closed and self._proc.alive and self._proc.generation == self._generation

    def _status(self) -> DatasetStatus:
        return self._proc.status.get(self._key) or DatasetStatus(0)

    @property
    def num_episodes(self) -> int:
        return self._status().num_episodes

    @property
    def last_rate(self) -> float | None:
        return self._status().last_rate

    def progress(self) -> tuple[SaveProgress, ...]:
        return self._status().progress

    def save_episode_async(
        self,
        annotation: EpisodeAnnotation,
        scene: Scene | None = None,
        *,
        context: dict | None = None,
        first: int | None = None,
    ) -> concurrent.futures.Future[SavedEpisode]:
        """Store the episode in progress (or its first ``first`` frames) in the pending folder and have
        the process save it; frames without images are drawn from ``scene``. Returns at once: the
        hand-over is the pending write (~0.1 s a recorded minute), never a wait on the process."""
        if not self.usable:
            raise CollectionError(f"{self.root.name} is no longer open in the save process; open it again")
        source, _, _ = self._buffer.store(
            self._store,
            annotation,
            context or {},
            first,
            undrawable=None if scene is not None else "pass the scene that draws them",
        )
        future = self._proc._future(self._key, source)
        call = self._proc._send(_save, self._key, source, scene)
        call.add_done_callback(lambda c: _fail_if_refused(c, future))
        return future

    def close(self, timeout: float | None = None) -> None:
        """Wait for this dataset's saves, then close it in the process (releasing its lock)."""
        if not self.usable:
            self._closed = True
            return
        self._closed = True
        self._buffer.discard()
        closed: concurrent.futures.Future = concurrent.futures.Future()
        with self._proc._lock:
            self._proc._closed[self._key] = closed
        self._proc._call(_begin_close, self._key)
        closed.result(timeout)


def _settle(f: concurrent.futures.Future, root: str, result, error: str | None) -> None:
    if error is not None:
        _fail(f, error)
        return
    if isinstance(result, SavedEpisode):
        log.info(
            "%s: saved episode %d (%d frames in %.1f s, %.1f frames/s)",
            Path(root).name,
            result.index,
            result.num_frames,
            result.seconds,
            result.num_frames / max(result.seconds, 1e-9),
        )
    with contextlib.suppress(concurrent.futures.InvalidStateError):
        f.set_result(result)


def _fail_if_refused(call: concurrent.futures.Future, save: concurrent.futures.Future) -> None:
    """The process could not queue a save (if it died, ``_broken`` has failed the save already)."""
    if not call.cancelled() and call.exception() is not None:
        _fail(save, _message(call.exception()))


def _fail(f: concurrent.futures.Future, message: str) -> None:
    with contextlib.suppress(concurrent.futures.InvalidStateError):
        f.set_exception(CollectionError(message))


# -- in the save process ------------------------------------------------------------------------


class _Saver:
    """The process's state: its render pool and open recorders, and what happened since the last poll."""

    def __init__(self, render_workers: int | None, nice: int) -> None:
        self.pool = RenderPool(render_workers, nice=nice)  # on top of this process's own
        self.recorders: dict = {}  # root -> collection.Recorder
        self.lock = threading.Lock()
        self.finished: list[tuple] = []  # (root, source, SavedEpisode | None, error | None)
        self.closed: list[tuple[str, str | None]] = []

    def watch(self, root: str, rec, future: concurrent.futures.Future) -> None:
        source = rec.source_of(future)

        def done(f: concurrent.futures.Future) -> None:
            e = f.exception()
            entry = (root, source, None, _message(e)) if e is not None else (root, source, f.result(), None)
            with self.lock:
                self.finished.append(entry)

        future.add_done_callback(done)

    def recorder(self, root: str):
        rec = self.recorders.get(root)
        if rec is None:
            raise CollectionError(f"dataset {root} is not open in the save process (open: {sorted(self.recorders)})")
        return rec


_saver: _Saver | None = None


def _lowered(nice: int) -> int:
    """The nice value ``nice`` steps below the calling thread's."""
    try:
        return min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice)
    except (AttributeError, OSError):
        return nice


def own_session() -> None:
    """Move this process, and the render workers it will start, into a session of their own.

    Linux's autogroup scheduler (on by default where no cgroup CPU controller takes over) shares the
    CPU between sessions first, and by nice value only within each. In the studio's session the
    save's workers, at nice 15, got only what the studio left of that session's share, while a
    browser drawing the page in software WebGL, in sessions of its own, took the rest: ~0.9 of 2 cores
    here. In a session of its own the save shares with the browser as an equal (render workers 0.66-0.68
    -> 0.81-0.84 core, the browser 0.89-0.91 -> 0.73-0.76, ``benchmarks/studio_save.py``), and the live
    loop, whose session uses less than its share, still wins its wake-ups. A terminal's Ctrl-C no
    longer reaches the save: the studio closes it, and ``PR_SET_PDEATHSIG`` ends it with the studio."""
    with contextlib.suppress(AttributeError, OSError):  # not Linux/Unix, or already a group leader
        os.setsid()


def _init(priority: int, render_nice: int, render_workers: int | None) -> None:
    global _saver
    die_with_parent()
    own_session()
    with contextlib.suppress(AttributeError, OSError):  # the parent has set it already, if it could
        if os.getpriority(os.PRIO_PROCESS, 0) < priority:
            os.setpriority(os.PRIO_PROCESS, 0, priority)
    # The studio logs each save's line when the report reaches it: once, where its log is read.
    logging.getLogger("collection.recorder").setLevel(logging.WARNING)
    _saver = _Saver(render_workers, render_nice)
    # Start the render workers now, and import lerobot before the first open.
    _saver.pool.warm_up(None, wait=False)
    import lerobot.datasets.lerobot_dataset  # noqa: F401

    freeze_imports()


def _message(e: BaseException) -> str:
    return str(e) if isinstance(e, CollectionError) else f"{type(e).__name__}: {e}"


def _status(rec) -> DatasetStatus:
    return DatasetStatus(rec.num_episodes, rec.progress(), rec.last_rate)


def _open(root: str, schema: DatasetSchema, recorder_kwargs: dict) -> dict:
    from collection.recorder import Recorder

    s = _saver
    if root in s.recorders:
        raise CollectionError(f"dataset {root} is already open in the save process")

    def render_pending(pending: PendingEpisode):
        scene = scene_of(pending, schema)
        return None if scene is None else PooledRenderer(s.pool, scene)

    rec = Recorder(root, schema, render_pending=render_pending, **recorder_kwargs)
    s.recorders[root] = rec
    for f in rec.resumed:
        s.watch(root, rec, f)
    return {
        "resumed": [rec.source_of(f) for f in rec.resumed],
        "problems": list(rec.pending_problems),
        "status": _status(rec),
    }


def _save(root: str, source: str, scene: Scene | None) -> None:
    s = _saver
    rec = s.recorder(root)
    render = None if scene is None else PooledRenderer(s.pool, scene)
    s.watch(root, rec, rec.queue_stored(source, render))


def _warm(scene: Scene) -> None:
    _saver.pool.warm_up(scene, wait=False)


def _poll() -> dict:
    s = _saver
    with s.lock:
        finished, s.finished = s.finished, []
        closed, s.closed = s.closed, []
    # Read after draining: a save reported finished is already counted in num_episodes.
    return {
        "finished": finished,
        "closed": closed,
        "datasets": {root: _status(rec) for root, rec in list(s.recorders.items())},
    }


def _begin_close(root: str) -> None:
    """Close a dataset on a thread of its own: its saves may take minutes, and polls go on meanwhile."""
    s = _saver
    rec = s.recorder(root)

    def close() -> None:
        error = None
        try:
            rec.close()
        except Exception as e:  # noqa: BLE001 - reported to the closing caller
            error = _message(e)
        with s.lock:
            s.recorders.pop(root, None)
            s.closed.append((root, error))

    threading.Thread(target=close, name="wall-save-close", daemon=True).start()


def _shutdown() -> dict:
    """Close every dataset (waiting for its saves) and the render pool; the last report."""
    s = _saver
    for root, rec in list(s.recorders.items()):
        try:
            rec.close()
        except Exception:  # noqa: BLE001 - the failure is in that save's report; close the others
            log.exception("closing %s failed", root)
        s.recorders.pop(root, None)
    s.pool.close()
    return _poll()
