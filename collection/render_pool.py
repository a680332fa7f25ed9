"""Render recorded frames from their physics states in worker processes, one EGL context each.

Rendering the three cameras is most of what saving an episode costs (~29 ms of ~42 ms a frame at
224² on a CPU), and MuJoCo's software renderer keeps one core busy per context (each worker has
llvmpipe draw on its own thread: ``sim.env_defaults.WORKER_DEFAULTS``). So saves render in
a pool of processes: each worker keeps the scene of the (robot, task, seed) it was last asked for,
loads a physics state into it and draws the cameras. Frames go out in chunks to all workers at once
and come back in order, so one save uses every core the pool has.

Workers are started with ``spawn`` (forking a process that runs viser / torch threads is unsafe),
die with their parent (``PR_SET_PDEATHSIG``: a killed studio leaves no renderers behind) and may
run at a lower priority (``nice``) so the studio's live loop keeps its ticks.

Usage::

    pool = RenderPool(workers=2)
    for images in pool.render_many(Scene("aloha", "color_block_sorting", seed=3, image_size=(224, 224)),
                                   states):   # (N, P) float64
        ...                                  # camera -> (H, W, 3) uint8, frame by frame, in order
    pool.close()
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import multiprocessing
import multiprocessing.connection
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from collection.errors import CollectionError

CHUNK = 8  # frames per task: big enough to amortise the pipe, small enough to keep workers even
AHEAD = 6  # chunks in flight per worker: none waits while the caller consumes, and a stream started
# early covers the ~3 s an episode's save spends after its last frame


@dataclass(frozen=True)
class Scene:
    """What a worker needs to rebuild a recorded scene: rendering is a function of the physics state."""

    robot: str
    task: str
    seed: int
    image_size: tuple[int, int]  # (height, width)
    fps: int = 30
    cameras: tuple[str, ...] | None = None  # None: every camera of the robot


def default_workers() -> int:
    """Every core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class RenderPool:
    """A pool of render processes; ``render_many`` is safe to call from several threads at once."""

    def __init__(self, workers: int | None = None, nice: int = 0) -> None:
        workers = default_workers() if workers is None else workers
        if not isinstance(workers, int) or workers < 1:
            raise CollectionError(f"render workers must be a positive integer, got {workers!r}")
        self.workers = workers
        self.nice = nice
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def _pool(self) -> concurrent.futures.ProcessPoolExecutor:
        with self._lock:
            if self._executor is None:
                executor = concurrent.futures.ProcessPoolExecutor(
                    max_workers=self.workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(self.nice,),
                )
                # The executor starts a worker on a submit that finds none idle, from the submitting
                # thread; a worker dies with the thread that started it (die_with_parent). So start
                # them all now from a thread that lasts as long as this process, not from whichever
                # thread first saves (a dataset's save thread ends when the dataset is closed).
                try:
                    _SPAWNER.submit(lambda: [executor.submit(_warm, None) for _ in range(self.workers)]).result()
                except BaseException:
                    shut_down(executor)
                    raise
                self._executor = executor
            return self._executor

    def warm_up(self, scene: Scene | None = None, wait: bool = True) -> None:
        """Start the workers now (each takes ~2 s to import MuJoCo and build a scene) instead of on
        the first save; with ``scene`` they also build it and draw one frame. ``wait=False`` returns
        at once (a failure then shows on the first render; a broken pool is restarted on it)."""
        try:
            with self._restart_if_broken():
                futures = [self._pool().submit(_warm, scene) for _ in range(self.workers)]
        except CollectionError:
            if wait:
                raise
            return
        if wait:
            for f in futures:
                f.result()

    def render_many(self, scene: Scene, states: np.ndarray) -> RenderStream:
        """camera -> (H, W, 3) uint8 for each row of ``states`` (N, P), in order, as they are drawn.

        Nothing is sent to the workers until the first frame is asked for, or ``start()``."""
        states = np.asarray(states, np.float64)
        if states.ndim != 2:
            raise CollectionError(f"physics states must be (N, P), got shape {states.shape}")
        return RenderStream(self, scene, states)

    @contextlib.contextmanager
    def _restart_if_broken(self, cleanup: Callable[[], None] | None = None) -> Iterator[None]:
        """A dead worker breaks the whole pool, on submit as on result: reset it and say so."""
        try:
            yield
        except concurrent.futures.process.BrokenProcessPool as e:
            if cleanup is not None:
                cleanup()
            self._reset()
            raise CollectionError(f"a render worker died ({e}); the pool restarts on the next save") from e

    def _reset(self, timeout: float = 0.0) -> None:
        """Drop the executor (the next submit starts a new one), see :func:`shut_down`."""
        with self._lock:
            executor, self._executor = self._executor, None
        if executor is not None:
            shut_down(executor, timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Stop the workers; one that has not exited ``timeout`` s after being asked is killed (a
        renderer holds nothing to flush)."""
        self._reset(timeout)

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def shut_down(executor: concurrent.futures.ProcessPoolExecutor, timeout: float = 0.0) -> None:
    """Shut ``executor`` down, cancelling what has not started; with ``timeout``, kill its workers
    that have not exited by then. Seen once in the test suite: after ``shutdown`` CPython 3.11's
    executor left idle workers waiting for a task, and its own join never returned."""
    procs = list((getattr(executor, "_processes", None) or {}).values())  # private, CPython 3.9-3.13
    executor.shutdown(wait=False, cancel_futures=True)
    if timeout > 0:
        stuck = running(procs, timeout)
        for proc in stuck:
            proc.kill()
        running(stuck, 1.0)


def running(procs: list[multiprocessing.process.BaseProcess], timeout: float = 0.0) -> list:
    """The processes still running once ``timeout`` s have passed (or all have exited). Asks each
    process's sentinel, not ``is_alive()``: the executor's own thread may reap a child first, and
    ``is_alive()`` then reports it alive for good (its ``waitpid`` fails with ECHILD)."""
    sentinels = {}
    for p in procs:
        try:
            sentinels[p.sentinel] = p
        except ValueError:  # closed: it was joined, so it has exited
            pass
    deadline = time.monotonic() + timeout
    while sentinels:
        ready = multiprocessing.connection.wait(list(sentinels), max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        for s in ready:
            sentinels.pop(s)
    return list(sentinels.values())


class RenderStream:
    """The frames of one ``render_many`` call. At most ``workers * AHEAD`` chunks are in flight, so
    frames drawn ahead of the caller stay bounded (~100 frames).

    ``start()`` sends the first chunks at once: a recorder starts the next episode's stream while
    it finishes writing the current one, so the workers do not idle through that tail.
    """

    def __init__(self, pool: RenderPool, scene: Scene, states: np.ndarray) -> None:
        self.pool, self.scene, self.states = pool, scene, states
        self._starts = iter(range(0, len(states), CHUNK))
        self._inflight: collections.deque[concurrent.futures.Future] = collections.deque()
        self._ready: collections.deque[dict[str, np.ndarray]] = collections.deque()
        self._started = False

    def start(self) -> RenderStream:
        if not self._started:  # marked only once sent, so a failed start is tried again
            with self.pool._restart_if_broken(self.close):
                while len(self._inflight) < self.pool.workers * AHEAD and self._submit_next():
                    pass
            self._started = True
        return self

    def _submit_next(self) -> bool:
        start = next(self._starts, None)
        if start is None:
            return False
        chunk = self.states[start : start + CHUNK]
        self._inflight.append(self.pool._pool().submit(_render_chunk, self.scene, chunk))
        return True

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        self.start()
        if not self._ready:
            if not self._inflight:
                raise StopIteration
            with self.pool._restart_if_broken(self.close):
                chunk = self._inflight.popleft().result()
                self._submit_next()
            self._ready.extend(chunk)
        return self._ready.popleft()

    def close(self) -> None:
        """Cancel the chunks not drawn yet (a stream abandoned mid-way, e.g. by a failed save)."""
        for f in self._inflight:
            f.cancel()
        self._inflight.clear()
        self._starts = iter(())


class PooledRenderer:
    """A recorder ``render`` callback backed by a pool: ``render_many`` draws a whole episode in
    parallel; calling it draws one frame (the recorder uses ``render_many`` when it is there)."""

    def __init__(self, pool: RenderPool, scene: Scene) -> None:
        self.pool = pool
        self.scene = scene

    def render_many(self, states: np.ndarray) -> RenderStream:
        return self.pool.render_many(self.scene, states)

    def __call__(self, physics_state: np.ndarray) -> dict[str, np.ndarray]:
        return next(iter(self.render_many(np.asarray(physics_state)[None])))


# -- in the worker processes ------------------------------------------------------------------------

_envs: dict[tuple, object] = {}  # (robot, task, fps, image_size) -> the worker's env of that scene


# The one thread every pool starts its workers from, kept until this process exits (an executor
# starts its thread on the first submit, so importing this module starts nothing).
_SPAWNER = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="wall-render-spawn")


def _init_worker(nice: int) -> None:
    from sim.env_defaults import configure_environment

    configure_environment(render_worker=True)  # a spawned process: an entry point of its own
    die_with_parent()
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass


def die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (a kill -9 of the parent included).

    Linux sends it when the *thread* that spawned this process ends, so spawn such a process from
    a thread that lives as long as it should (``RenderPool`` starts its workers from one of its own;
    ``collection.save_process`` spawns from its poll thread)."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the executor's pipes still end the worker once the parent is gone


def _env_for(scene: Scene):
    from sim.env import make_env

    key = (scene.robot, scene.task, scene.fps, tuple(scene.image_size))
    env = _envs.get(key)
    if env is None:
        env = _envs[key] = make_env(
            scene.robot, scene.task, seed=scene.seed, fps=scene.fps, image_size=tuple(scene.image_size)
        )
        env.reset(seed=scene.seed)
    elif env.seed != scene.seed:
        env.reset(seed=scene.seed)  # another layout may change the model (object count, geoms)
    return env


def _warm(scene: Scene | None) -> None:
    import sim  # noqa: F401  (MuJoCo with EGL)

    if scene is not None:  # one frame builds the cameras' GL contexts too (~1 s a worker on a CPU)
        _render_chunk(scene, _env_for(scene).physics_state()[None])


def _render_chunk(scene: Scene, states: np.ndarray) -> list[dict[str, np.ndarray]]:
    env = _env_for(scene)
    cams = scene.cameras or tuple(env.robot.cameras)
    h, w = scene.image_size
    out = []
    for state in states:
        env.set_physics_state(state)
        out.append({c: env.render(c, w, h) for c in cams})
    return out
