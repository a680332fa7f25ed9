"""Drives the studio's live robot with a policy: a worker process + a realtime :class:`Rollout`.

The studio's control thread asks :meth:`RolloutDriver.next_target` for every tick's target instead
of the teleop command (one hook in ``Studio._tick``), so the scene mirror, the camera feed, the
rubric panel and the recorder show and record the rollout exactly as they do teleoperation. The
worker is started off the GUI thread (loading takes seconds); until it is ready the robot holds.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import AppError
from app.rollouts.engine import ChunkEvent, Rollout, RolloutConfig
from sim import action_space as A

STATES = ("loading", "running", "done", "stopped", "failed")


@dataclass
class DriverStatus:
    state: str = "loading"
    message: str = ""
    chunks: int = 0
    latency_s: float | None = None
    skipped: int | None = None
    faults: list[dict] = field(default_factory=list)
    held_by: dict | None = None
    progress: float = 0.0
    steps: int = 0
    chunk_paths: list[np.ndarray] | None = None  # world-frame EE path per arm of the newest chunk, (K, 3)
    chunk_serial: int = 0


def chunk_world_paths(event: ChunkEvent, view) -> list[np.ndarray] | None:
    """The chunk's EE target positions in the world frame, one (K, 3) path per arm."""
    if event.targets is None:
        return None
    bp, br = view.base_pose()
    return [event.targets.pos[event.skipped :, i] @ br.T + bp for i in range(len(A.ARMS))]


class RolloutDriver:
    def __init__(
        self,
        studio,
        checkpoint: str | Path,
        instruction: str | None = None,
        smooth: bool = True,
        threads: int = 1,
        timeout_s: float = 10.0,
    ) -> None:
        self.studio = studio
        self.checkpoint = str(checkpoint)
        self.instruction = instruction
        self.config = RolloutConfig(clock="realtime", smooth=smooth, timeout_s=timeout_s, stop_on_success=True)
        self.threads = threads
        self.status = DriverStatus()
        self.worker = None
        self.rollout: Rollout | None = None
        self._lock = threading.Lock()
        self._stopped = threading.Event()

    # -- lifecycle (GUI thread) ------------------------------------------------------------------

    def start(self) -> None:
        """Begin loading the worker in the background; the robot holds meanwhile."""
        threading.Thread(target=self._load, name="wall-policy-load", daemon=True).start()

    def _load(self) -> None:
        from app.rollouts.policy_worker import PolicyWorker

        try:
            worker = PolicyWorker(self.checkpoint, threads=self.threads)
            self.worker = worker
            worker.start()
        except Exception as exc:  # noqa: BLE001 - shown on the page
            self._set(state="failed", message=f"could not load the policy: {exc}")
            return
        if self._stopped.is_set():
            worker.close()
            return
        with self.studio.loop.exclusive():
            env = self.studio.env
            self.rollout = Rollout(env, worker, self.config, instruction=self.instruction, on_chunk=self._on_chunk)
        self._set(state="running", message=f"policy {Path(self.checkpoint).name} driving the robot")

    def stop(self, reason: str = "stopped by the operator") -> None:
        self._stopped.set()
        if self.status.state in ("loading", "running"):
            self._set(state="stopped", message=reason)
        if self.worker is not None:
            self.worker.close()

    # -- control thread --------------------------------------------------------------------------

    def next_target(self, fallback: A.WholeBodyTarget) -> A.WholeBodyTarget:
        """This tick's target: the rollout's while it runs, else ``fallback`` (the held teleop command)."""
        r = self.rollout
        if r is None or self.status.state != "running":
            return fallback
        target = r.next_target()
        env = r.env
        with self._lock:
            s = self.status
            s.steps, s.progress = r.steps, float(env.rubric.progress)
            s.faults, s.held_by = [f.to_dict() for f in r.faults[-5:]], r.latched.to_dict() if r.latched else None
        if r.done:
            self._set(
                state="done", message=f"finished: progress {env.rubric.progress:.0f}%, success {env.rubric.success}"
            )
        return target

    def _on_chunk(self, event: ChunkEvent) -> None:
        paths = chunk_world_paths(event, self.rollout.env.view) if self.rollout else None
        with self._lock:
            s = self.status
            s.chunks += 1
            s.latency_s, s.skipped = event.latency_s, event.skipped
            if paths is not None:
                s.chunk_paths, s.chunk_serial = paths, s.chunk_serial + 1

    def _set(self, **values: Any) -> None:
        with self._lock:
            for k, v in values.items():
                setattr(self.status, k, v)

    def snapshot(self) -> DriverStatus:
        with self._lock:
            return DriverStatus(**self.status.__dict__)

    @property
    def active(self) -> bool:
        return self.status.state in ("loading", "running")

    def result(self) -> dict | None:
        return self.rollout.result() if self.rollout else None


def wait_until(driver: RolloutDriver, states: tuple[str, ...], timeout: float) -> str:
    """Block until the driver reaches one of ``states`` (tests); returns the state."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if driver.status.state in states:
            return driver.status.state
        time.sleep(0.05)
    raise AppError(f"rollout driver stayed {driver.status.state!r} (wanted {states}) for {timeout:.0f} s")
