"""Camera streaming: renders the live robot's cameras at panel size on the feed's own thread.

This is the logic behind the camera panels (their view is :mod:`app.panels.cameras`). The feed renders from the newest tick snapshot only (stale ticks are skipped), on its own render twin,
so a slow software rasteriser lowers the panel rate but never the control rate. While episodes save in
the background (``busy()``) the feed drops to ``busy_hz``: on a CPU its three cameras cost as much as
a save's renderer, and the save needs those cycles more than a preview does. Other panels that need
an image of the live scene (Ask) ask the feed with :meth:`CameraFeed.render_now`, which renders on the
feed's thread: the twin's GL contexts are bound to it, and a render from any other thread would fail.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from app.errors import AppError
from app.live.latest import Latest
from app.live.priority import CAMERA_NICE, lower_current_thread
from app.live.render_twin import EnvSpec, RenderTwin
from app.live.sim_loop import RateMeter


@dataclass(frozen=True)
class CameraFrame:
    epoch: int  # env generation the images belong to
    frame: int  # live tick they were rendered from
    images: dict[str, np.ndarray]  # camera -> (h, w, 3) uint8


class CameraFeed:
    def __init__(
        self,
        snapshots: Latest,
        size: int = 112,
        max_hz: float = 15.0,
        on_error: Callable[[BaseException], None] | None = None,
        busy: Callable[[], bool] | None = None,
        busy_hz: float = 5.0,
    ) -> None:
        self._snapshots = snapshots
        self.size = int(size)
        self.period = 1.0 / max_hz
        self.busy_period = max(self.period, 1.0 / busy_hz)
        self._busy = busy
        self.frames: Latest[CameraFrame] = Latest()
        self.meter = RateMeter(window=100)
        self._on_error = on_error
        self._twin: RenderTwin | None = None
        self._want: tuple | None = None  # (epoch, spec, prepared scene or None) the twin should match
        self._twin_epoch = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._requests: queue.SimpleQueue = queue.SimpleQueue()  # (cameras, size, future) for render_now
        self.enabled = True

    def slowed(self) -> bool:
        """Whether the feed runs at ``busy_hz`` now (background saves are running)."""
        return self._busy is not None and self._busy()

    def current_period(self) -> float:
        return self.busy_period if self.slowed() else self.period

    def retarget(self, epoch: int, spec: EnvSpec, scene=None) -> None:
        """The live env changed (new robot/task/seed); the feed thread rebuilds its twin lazily, from
        a copy of ``scene`` (the live env's new ``sim.PreparedScene``) when given: the twin shares
        this process's GIL with the control loop, and building a layout holds it for ~70 ms."""
        self._want = (epoch, spec, scene)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="wall-camera-feed", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._thread = None

    def render_once(self, snap) -> CameraFrame | None:
        """Render one snapshot now (the feed thread's body; tests call it directly)."""
        self._sync_twin()
        if self._twin is None or snap is None or snap.epoch != self._twin_epoch:
            return None
        start = time.perf_counter()
        images = self._twin.render(snap.physics_state, (self.size, self.size))
        self.meter.add(start, time.perf_counter() - start)
        out = CameraFrame(snap.epoch, snap.frame, images)
        self.frames.put(out)
        return out

    def render_now(
        self, cameras: tuple[str, ...], size: tuple[int, int], timeout: float = 30.0
    ) -> dict[str, np.ndarray]:
        """Images of the newest tick at ``size`` = (height, width), rendered on the feed's thread."""
        t = self._thread
        if t is None or not t.is_alive() or threading.current_thread() is t:
            return self._render_request(tuple(cameras), size)
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._requests.put((tuple(cameras), size, future))
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            raise AppError(f"the camera renderer did not answer within {timeout:.0f} s; try again") from None

    def _render_request(self, cameras: tuple[str, ...], size: tuple[int, int]) -> dict[str, np.ndarray]:
        for _ in range(20):  # right after a reset the newest snapshot may still be the old scene's
            self._sync_twin()
            _, snap = self._snapshots.get()
            if self._twin is not None and snap is not None and snap.epoch == self._twin_epoch:
                return self._twin.render(snap.physics_state, size, cameras)
            self._snapshots.wait_newer(self._snapshots.get()[0], timeout=0.1)
        raise AppError("the scene is being rebuilt; ask again in a moment")

    def _serve_requests(self) -> None:
        while True:
            try:
                cameras, size, future = self._requests.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(self._render_request(cameras, size))
            except BaseException as exc:  # noqa: BLE001 - handed to the caller, who shows it
                future.set_exception(exc)

    def _sync_twin(self) -> None:
        want = self._want
        if want is None or want[0] == self._twin_epoch:
            return
        epoch, spec, scene = want
        if self._twin is not None and self._twin.spec.robot == spec.robot and self._twin.spec.task == spec.task:
            self._twin.reseed(spec.seed, scene)
        else:
            if self._twin is not None:
                self._twin.close()
            self._twin = RenderTwin(spec)
        self._twin_epoch = epoch

    def _run(self) -> None:
        lower_current_thread(CAMERA_NICE)
        version = 0
        while not self._stop.is_set():
            begin = time.perf_counter()
            self._serve_requests()
            version, snap = self._snapshots.wait_newer(version, timeout=0.2)
            if snap is None or not self.enabled:
                continue
            try:
                self.render_once(snap)
            except Exception as exc:  # noqa: BLE001 - a render failure must not kill the feed
                if self._on_error is not None:
                    self._on_error(exc)
                self._stop.wait(1.0)
            period = self.current_period()
            rest = period - (time.perf_counter() - begin)
            while rest > 0 and not self._stop.is_set():  # keep serving render_now while pacing the feed
                self._serve_requests()
                self._stop.wait(min(rest, 0.05))
                rest = period - (time.perf_counter() - begin)
        self._serve_requests()
        if self._twin is not None:  # GL contexts belong to this thread: free them here
            self._twin.close()
            self._twin = None
