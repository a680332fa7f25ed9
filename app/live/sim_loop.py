"""A real-time loop thread: runs ``tick()`` at a fixed rate, independent of browsers and rendering.

Everything that touches the live ``Env`` either runs inside ``tick`` or inside ``with loop.exclusive():``,
so the control thread never races a GUI callback. What creates or frees GL contexts (reset, rebuild,
close: MuJoCo renderers are bound to the thread that made them, and the policy rollout renders the live
env on the control thread) goes through :meth:`SimLoop.call`, which runs it *on* the control thread.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from app.errors import AppError

STATS_WINDOW = 600  # ticks kept for rate / percentile statistics


@dataclass(frozen=True)
class LoopStats:
    ticks: int
    rate_hz: float  # achieved tick rate over the window
    p50_ms: float  # tick compute time
    p99_ms: float
    max_ms: float
    overruns: int  # ticks that started more than one period late


class RateMeter:
    """Rate and duration percentiles over the last ``window`` events (thread-safe enough: append is atomic)."""

    def __init__(self, window: int = STATS_WINDOW) -> None:
        self._starts: collections.deque[float] = collections.deque(maxlen=window)
        self._durations: collections.deque[float] = collections.deque(maxlen=window)
        self.count = 0

    def add(self, start: float, duration: float) -> None:
        self._starts.append(start)
        self._durations.append(duration)
        self.count += 1

    def rate(self) -> float:
        starts = list(self._starts)
        if len(starts) < 2 or starts[-1] <= starts[0]:
            return 0.0
        return (len(starts) - 1) / (starts[-1] - starts[0])

    def percentiles_ms(self) -> tuple[float, float, float]:
        d = np.array(list(self._durations)) * 1e3
        if d.size == 0:
            return 0.0, 0.0, 0.0
        return float(np.percentile(d, 50)), float(np.percentile(d, 99)), float(d.max())

    def reset(self) -> None:
        self._starts.clear()
        self._durations.clear()
        self.count = 0


class SimLoop:
    """Calls ``tick()`` every ``1/fps`` seconds of wall time in a daemon thread.

    Deadlines advance by whole periods, so a slow tick delays the next but does not make the loop
    "catch up" with a burst; falling more than one period behind re-anchors the schedule (counted as an overrun).
    Exceptions from ``tick`` go to ``on_error`` and the loop keeps running.
    """

    def __init__(
        self,
        tick: Callable[[], None],
        fps: float,
        on_error: Callable[[BaseException], None] | None = None,
        name: str = "wall-sim-loop",
    ) -> None:
        if fps <= 0:
            raise AppError(f"fps must be positive, got {fps}")
        self._tick = tick
        self.period = 1.0 / fps
        self._on_error = on_error
        self._name = name
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._paused = threading.Event()
        self._thread: threading.Thread | None = None
        self._calls: queue.SimpleQueue[tuple[Callable[[], object], concurrent.futures.Future]] = queue.SimpleQueue()
        self.meter = RateMeter()
        self.overruns = 0

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._thread = None
        self._run_calls()  # calls queued while it stopped: run them here rather than leave callers waiting

    def on_loop_thread(self) -> bool:
        """Whether the caller is the thread that owns the live env (any thread while no loop thread runs)."""
        t = self._thread
        return t is None or not t.is_alive() or threading.current_thread() is t

    def call(self, fn: Callable[[], object], timeout: float = 60.0):
        """Run ``fn()`` on the control thread between two ticks and return its result (or raise its error).

        Without a running loop thread (tests, shutdown) it runs on the caller's thread under the loop lock.
        Do not call it while holding :meth:`exclusive` from another thread: the control thread would wait for
        that lock while the caller waits for the control thread.
        """
        if self.on_loop_thread():
            with self._lock:
                return fn()
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._calls.put((fn, future))
        self._wake.set()
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            raise AppError(f"the control loop did not run the request within {timeout:.0f} s (it is stalled)") from None

    def _run_calls(self) -> None:
        while True:
            try:
                fn, future = self._calls.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                with self._lock:
                    result = fn()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller, who raises it
                future.set_exception(exc)
            else:
                future.set_result(result)

    def pause(self, paused: bool) -> None:
        """Paused loops keep their thread but skip ``tick`` (the scene stays frozen)."""
        if paused:
            self._paused.set()
        else:
            self._paused.clear()

    @contextlib.contextmanager
    def exclusive(self) -> Iterator[None]:
        """Hold off ticks while the caller mutates what ``tick`` uses."""
        with self._lock:
            yield

    def step_once(self) -> None:
        """Run one tick synchronously (tests and benchmarks drive the loop without the thread)."""
        with self._lock:
            start = time.perf_counter()
            self._tick()
            self.meter.add(start, time.perf_counter() - start)

    def stats(self) -> LoopStats:
        p50, p99, mx = self.meter.percentiles_ms()
        return LoopStats(self.meter.count, self.meter.rate(), p50, p99, mx, self.overruns)

    def _run(self) -> None:
        deadline = time.perf_counter()
        while not self._stop.is_set():
            self._run_calls()
            now = time.perf_counter()
            if now < deadline:
                self._wake.wait(deadline - now)  # a queued call or stop() wakes it early
                self._wake.clear()
                continue
            if now - deadline > self.period:
                self.overruns += 1
                deadline = now
            if not self._paused.is_set():
                try:
                    self.step_once()
                except Exception as exc:  # noqa: BLE001 - the control thread must survive a bad tick
                    if self._on_error is not None:
                        self._on_error(exc)
            deadline += self.period
