"""Closed-loop rollouts: a policy (worker process or thread) drives a sim env through chunk execution.

Chunks are requested asynchronously: once the executing chunk has fewer rows left than the
estimated latency (in ticks) plus a margin, the next observation goes to the policy, and the robot
keeps executing meanwhile. A chunk predicted from the observation at tick ``t`` is executed from
row ``ceil(latency * fps)`` on, the tick it becomes current: the rows before it are already past.

Two clocks:

- ``realtime``: ticks are paced at the env's fps by the wall clock; a chunk becomes current on the
  first tick after it arrives (live browser rollouts).
- ``virtual``: sim time stands still while the policy computes a chunk; the chunk then becomes
  current at tick ``t + ceil(latency * fps)`` with the measured (or a fixed) latency, the previous
  chunk executing (or, when used up, holding its last row) meanwhile — what would have happened in
  real time. With a fixed latency the result does not depend on how busy the machine is (headless
  evaluation).

Safety (:mod:`sim.safety`): a chunk with NaN/inf or EE targets far outside the workspace is
rejected and the robot holds still until the next valid chunk; gripper, lift, head and base targets
beyond their ranges and small workspace overshoots are clipped, and the result counts both; a worker that dies, errors or does not answer within
``timeout_s`` makes the robot hold for the rest of the rollout. Every fault is kept with its reason.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from app.errors import AppError
from sim import action_space as A
from sim.chunk_executor import ChunkExecutor, ExecutorLimits
from sim.errors import SimError
from sim.safety import ChunkTargets, Fault, check_chunk, check_targets, chunk_targets, hold_target, limits_for

CLOCKS = ("virtual", "realtime")
INITIAL_LATENCY_S = 0.3  # latency estimate before the first chunk is measured


@dataclass(frozen=True)
class RolloutConfig:
    clock: str = "virtual"
    smooth: bool = True  # ruckig streaming; False = raw chunk rows (for comparison)
    max_steps: int | None = None  # None = the task's max_steps
    horizon: int | None = None  # chunk rows executed; None = the checkpoint's execute_rows, else one second
    timeout_s: float = 30.0  # an unanswered request this old is a fault
    latency_s: float | None = None  # virtual clock: a fixed latency instead of the measured one
    margin_ticks: int = 2
    stop_on_success: bool = True
    executor_limits: ExecutorLimits = field(default_factory=ExecutorLimits)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise AppError(f"clock must be one of {CLOCKS}, got {self.clock!r}")
        if self.timeout_s <= 0:
            raise AppError(f"timeout_s must be positive, got {self.timeout_s}")


@dataclass
class _Request:
    id: int
    obs_frame: int
    t_obs: float  # wall clock when the observation was taken
    pose: dict  # EE poses (base frame) at the observation: what the chunk is relative to
    lift: float
    head: np.ndarray


@dataclass
class ChunkEvent:
    """One chunk that became current (or was rejected)."""

    obs_frame: int
    frame: int  # tick it became current
    latency_s: float
    skipped: int  # rows skipped for latency
    timing: dict
    targets: ChunkTargets | None  # None when rejected
    fault: Fault | None = None
    clipped: dict[str, float] = field(default_factory=dict)  # what safety saturated, by how much

    def to_dict(self) -> dict:
        return {
            "obs_frame": self.obs_frame,
            "frame": self.frame,
            "latency_s": round(self.latency_s, 4),
            "skipped": self.skipped,
            "timing": {k: round(float(v), 3) for k, v in self.timing.items()},
            "rejected": self.fault.to_dict() if self.fault else None,
            "clipped": dict(self.clipped),
        }


def _clip_summary(chunks: list[ChunkEvent]) -> dict[str, dict[str, float]]:
    """Per clipped kind: how many chunks it touched and the largest correction."""
    out: dict[str, dict[str, float]] = {}
    for c in chunks:
        for kind, amount in c.clipped.items():
            row = out.setdefault(kind, {"chunks": 0, "max": 0.0})
            row["chunks"] += 1
            row["max"] = max(row["max"], amount)
    return out


class Rollout:
    def __init__(
        self,
        env,
        policy,
        config: RolloutConfig = RolloutConfig(),
        instruction: str | None = None,
        on_chunk: Callable[[ChunkEvent], None] | None = None,
        on_frame: Callable[[Any, A.WholeBodyTarget], None] | None = None,
        cameras: tuple[str, ...] | None = None,
    ) -> None:
        self.env, self.policy, self.config = env, policy, config
        self.instruction = instruction or env.instruction.goal
        self.on_chunk, self.on_frame = on_chunk, on_frame
        meta = getattr(policy, "metadata", None) or {}
        contract = meta.get("contract") or {}
        self.cameras = tuple(cameras or contract.get("cameras") or env.robot.cameras)
        # Render at the size the policy was trained on (a checkpoint records it), else the env's.
        self.image_sizes = {
            c: tuple(contract["image_size"][c]) if c in (contract.get("image_size") or {}) else env.image_size
            for c in self.cameras
        }
        model_h = int(meta.get("horizon") or 10**6)
        # Rows executed per chunk: the config's, else what the checkpoint's recipe says, else one second.
        self.horizon = min(config.horizon or contract.get("execute_rows") or env.fps, model_h)
        self.max_steps = config.max_steps or env.task.max_steps
        self.limits = limits_for(env)
        self.mask = env.robot.dof_mask
        self.executor = ChunkExecutor(env.fps, config.executor_limits, config.smooth)
        self.executor.reset(hold_target(env))
        self.pending: _Request | None = None
        self.ready: tuple[dict, _Request, int, float] | None = None  # virtual: (reply, request, frame, latency)
        self.latched: Fault | None = None
        self.faults: list[Fault] = []
        self.chunks: list[ChunkEvent] = []
        self.latency_est = INITIAL_LATENCY_S
        self.wait_s = 0.0  # virtual clock: time spent waiting for the policy
        self.steps = 0

    # -- requests ----------------------------------------------------------------------------------

    def observation(self) -> dict:
        env = self.env
        images = {c: env.render(c, height=self.image_sizes[c][0], width=self.image_sizes[c][1]) for c in self.cameras}
        return {"images": images, "state": env.state(), "instruction": self.instruction, "dof_mask": self.mask}

    def _request(self) -> None:
        v = self.env.view
        pose = self.env.controller.current_pose()
        obs = self.observation()
        # Latency counts from here: rendering stands in for a camera capture, which costs ~nothing.
        t = time.perf_counter()
        rid = self.policy.submit(obs)
        self.pending = _Request(rid, self.env.frame, t, pose, v.lift_height(), v.head_angles())

    def _needs_request(self) -> bool:
        if self.pending is not None or self.ready is not None or self.latched is not None:
            return False
        if self.executor.chunk is None:
            return True
        return self.executor.remaining <= math.ceil(self.latency_est * self.env.fps) + self.config.margin_ticks

    def _fault(self, fault: Fault, latch: bool) -> None:
        self.faults.append(fault)
        if latch:
            self.latched = fault
            self.pending = self.ready = None
        self.executor.reset(hold_target(self.env))  # hold still from where the robot is now

    def _check_health(self) -> None:
        if self.pending is None or self.latched is not None:
            return
        frame = self.env.frame
        if not self.policy.alive:
            self._fault(Fault("worker_died", self.policy.exit_reason, frame), latch=True)
        elif time.perf_counter() - self.pending.t_obs > self.config.timeout_s:
            self._fault(
                Fault("timeout", f"policy did not answer within {self.config.timeout_s:g} s", frame), latch=True
            )

    def _receive(self, timeout: float) -> None:
        msg = self.policy.poll(timeout)
        while msg is not None:
            self._handle(msg)
            msg = self.policy.poll(0.0)

    def _handle(self, msg: dict) -> None:
        req = self.pending
        if req is None or msg.get("id") not in (req.id, None):
            return  # a stale reply (from before a fault) or another client's question
        self.pending = None
        if msg["type"] == "error":
            self._fault(
                Fault("worker_error", f"policy error: {msg['message']}", self.env.frame), latch=msg.get("id") is None
            )
            return
        latency = time.perf_counter() - req.t_obs
        planned = latency if self.config.latency_s is None or self.config.clock == "realtime" else self.config.latency_s
        self.latency_est = planned if not self.chunks else 0.5 * (self.latency_est + planned)
        if self.config.clock == "realtime":
            self._activate(msg, req, latency)
        else:
            lat = self.config.latency_s if self.config.latency_s is not None else latency
            self.ready = (msg, req, req.obs_frame + math.ceil(lat * self.env.fps - 1e-9), latency)

    def _activate(self, msg: dict, req: _Request, latency: float) -> None:
        frame = self.env.frame
        skipped = frame - req.obs_frame
        chunk = np.asarray(msg["actions"], dtype=np.float64)[: self.horizon]
        event = ChunkEvent(req.obs_frame, frame, latency, skipped, dict(msg.get("timing") or {}), None)
        fault = (
            check_chunk(chunk, frame) if chunk.ndim == 2 else Fault("worker_error", f"chunk shape {chunk.shape}", frame)
        )
        if fault is None:
            try:
                targets = chunk_targets(chunk, req.pose, self.mask, req.lift, req.head)
            except SimError as exc:
                fault = Fault("worker_error", str(exc), frame)
            else:
                verdict = check_targets(targets, self.limits, frame)
                fault, event.clipped = verdict.fault, verdict.clipped
        if fault is not None:
            event.fault = fault
            self._fault(fault, latch=False)
        else:
            event.targets = targets
            self.executor.set_chunk(targets, min(skipped, len(targets) - 1))
        self.chunks.append(event)
        if self.on_chunk is not None:
            self.on_chunk(event)

    # -- ticking -----------------------------------------------------------------------------------

    def _wait_virtual(self) -> None:
        """Virtual clock: sim time waits for the pending reply (or a fault)."""
        t0 = time.perf_counter()
        while self.pending is not None and self.latched is None:
            self._receive(0.05)
            self._check_health()
        self.wait_s += time.perf_counter() - t0

    def next_target(self) -> A.WholeBodyTarget:
        """Everything of a control tick but the physics: collect replies, maybe request the next
        chunk, and return the target to command now (the studio's control loop calls this)."""
        self._check_health()
        self._receive(0.0)
        self._activate_ready()
        if self._needs_request():
            self._request()
            if self.config.clock == "virtual":
                # Sim time stands still while the policy thinks; the reply then becomes current
                # ceil(latency * fps) ticks after the observation, the old chunk running meanwhile.
                self._wait_virtual()
                self._activate_ready()
        try:
            target = self.executor.step()
        except SimError as exc:
            self._fault(Fault("executor", str(exc), self.env.frame), latch=False)
            target = self.executor.step()
        if self.on_frame is not None:
            self.on_frame(self, target)
        self.steps += 1
        return target

    def _activate_ready(self) -> None:
        if self.ready is not None and self.env.frame >= self.ready[2]:
            msg, req, _, latency = self.ready
            self.ready = None
            self._activate(msg, req, latency)

    def tick(self) -> dict:
        """One control tick: :meth:`next_target`, then step the env with it."""
        return self.env.step_targets(self.next_target())

    @property
    def done(self) -> bool:
        env = self.env
        return self.steps >= self.max_steps or (self.config.stop_on_success and env.rubric.success)

    def run(self, stop: threading.Event | None = None, on_tick: Callable[[dict], None] | None = None) -> dict:
        """Tick until done (or ``stop``); returns :meth:`result`."""
        period = 1.0 / self.env.fps
        deadline = time.perf_counter()
        while not self.done and not (stop is not None and stop.is_set()):
            out = self.tick()
            if on_tick is not None:
                on_tick(out)
            if self.config.clock == "realtime":
                deadline += period
                rest = deadline - time.perf_counter()
                if rest > 0:
                    time.sleep(rest)
                elif rest < -5 * period:
                    deadline = time.perf_counter()  # fell far behind: do not try to catch up
        return self.result()

    def result(self) -> dict:
        env = self.env
        lat = [c.latency_s for c in self.chunks]
        model_ms = [c.timing.get("infer_ms", 0.0) for c in self.chunks if c.timing]
        return {
            "task": env.task.name,
            "robot": env.robot.name,
            "seed": env.seed,
            "instruction": self.instruction,
            "steps": self.steps,
            "progress": float(env.rubric.progress),
            "success": bool(env.rubric.success),
            "rubric": env.rubric.timeline(),
            "chunks": len(self.chunks),
            "rejected_chunks": sum(c.fault is not None for c in self.chunks),
            "clipped_chunks": sum(bool(c.clipped) for c in self.chunks),
            "executed_chunks": sum(c.fault is None for c in self.chunks),
            "clipped": _clip_summary(self.chunks),
            "latency_s": {"median": float(np.median(lat)) if lat else None, "max": float(max(lat)) if lat else None},
            "infer_ms_median": float(np.median(model_ms)) if model_ms else None,
            "skipped_actions": [c.skipped for c in self.chunks],
            "faults": [f.to_dict() for f in self.faults],
            "held_by": self.latched.to_dict() if self.latched else None,
            "smooth": self.config.smooth,
            "clock": self.config.clock,
        }
