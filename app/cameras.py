"""Live camera panels: the robot's cameras at panel size, rendered in their own thread.

The feed renders from the newest tick snapshot only (stale ticks are skipped), on its own render twin,
so a slow software rasteriser lowers the panel rate but never the control rate.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from app.latest import Latest
from app.priority import CAMERA_NICE, lower_current_thread
from app.render_twin import EnvSpec, RenderTwin
from app.sim_loop import RateMeter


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
    ) -> None:
        self._snapshots = snapshots
        self.size = int(size)
        self.period = 1.0 / max_hz
        self.frames: Latest[CameraFrame] = Latest()
        self.meter = RateMeter(window=100)
        self._on_error = on_error
        self._twin: RenderTwin | None = None
        self._want: tuple[int, EnvSpec] | None = None  # (epoch, spec) the twin should match
        self._twin_epoch = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.enabled = True

    def retarget(self, epoch: int, spec: EnvSpec) -> None:
        """The live env changed (new robot/task/seed); the feed thread rebuilds its twin lazily."""
        self._want = (epoch, spec)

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

    def _sync_twin(self) -> None:
        want = self._want
        if want is None or want[0] == self._twin_epoch:
            return
        epoch, spec = want
        if self._twin is not None and self._twin.spec.robot == spec.robot and self._twin.spec.task == spec.task:
            self._twin.reseed(spec.seed)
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
            version, snap = self._snapshots.wait_newer(version, timeout=0.5)
            if snap is None or not self.enabled:
                continue
            try:
                self.render_once(snap)
            except Exception as exc:  # noqa: BLE001 - a render failure must not kill the feed
                if self._on_error is not None:
                    self._on_error(exc)
                self._stop.wait(1.0)
            rest = self.period - (time.perf_counter() - begin)
            if rest > 0:
                self._stop.wait(rest)
        if self._twin is not None:  # GL contexts belong to this thread: free them here
            self._twin.close()
            self._twin = None
