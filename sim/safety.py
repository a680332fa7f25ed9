"""Safety checks on predicted action chunks, and the hold-still target used when one fails.

A chunk is rejected when it has NaN/inf entries or any row's absolute target leaves the robot's
limits: EE positions outside the workspace box (robot-base frame, around the arm mounts), gripper
openings outside [0, 1], lift or head targets outside their joint ranges, or base speeds above the
limit. Small overshoots (``tolerance``) are clipped rather than rejected, since a regression head
trained on targets at the range ends overshoots them a little. A failed check, a policy worker that
stops answering or dies, all end in the same place: the robot holds its current EE poses with zero
base velocity, and a :class:`Fault` says why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim import action_space as A
from sim.errors import SimError

FAULT_KINDS = ("non_finite", "workspace", "gripper", "lift", "head", "base_velocity", "timeout", "worker_died",
               "worker_error", "executor")


@dataclass(frozen=True)
class Fault:
    kind: str  # one of FAULT_KINDS
    message: str
    frame: int

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise SimError(f"unknown fault kind {self.kind!r}; valid: {', '.join(FAULT_KINDS)}")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "message": self.message, "frame": self.frame}


@dataclass(frozen=True)
class SafetyLimits:
    workspace_lo: tuple[float, float, float]  # base frame [m]
    workspace_hi: tuple[float, float, float]
    lift_range: tuple[float, float] | None  # None: the robot has no lift
    head_ranges: tuple[tuple[float, float], ...]  # () when it has no head
    max_base_linear: float = 0.5  # [m/s]
    max_base_angular: float = 1.0  # [rad/s]
    tolerance: float = 0.1  # gripper opening / range overshoot that is clipped, not rejected


def limits_for(env, reach: float = 0.75, below: float = 0.3) -> SafetyLimits:
    """The workspace box of ``env``'s robot: ``reach`` around both arm mounts, ``below`` under them."""
    mounts = np.array([env.view.to_base(env.view.body_pos(a.root_body)) for a in env.robot.arms.values()])  # (2, 3)
    lo = mounts.min(0) - np.array([reach, reach, below])
    hi = mounts.max(0) + reach
    robot = env.robot
    return SafetyLimits(
        workspace_lo=tuple(float(v) for v in lo),
        workspace_hi=tuple(float(v) for v in hi),
        lift_range=tuple(robot.lift_range) if robot.has_lift else None,
        head_ranges=tuple(tuple(r) for r in robot.head_ranges) if robot.has_head else (),
    )


@dataclass
class ChunkTargets:
    """Absolute per-row targets of one chunk in the robot-base frame (K rows)."""

    pos: np.ndarray  # (K, 2, 3) arms in sim.action_space.ARMS order
    rot: np.ndarray  # (K, 2, 3, 3)
    gripper: np.ndarray  # (K, 2)
    base_vel: np.ndarray  # (K, 3)
    lift: np.ndarray  # (K,)
    head: np.ndarray  # (K, 2)

    def __len__(self) -> int:
        return self.pos.shape[0]

    def row(self, k: int) -> A.WholeBodyTarget:
        return A.WholeBodyTarget(
            arms={arm: A.EETarget(self.pos[k, i].copy(), self.rot[k, i].copy(), float(self.gripper[k, i]))
                  for i, arm in enumerate(A.ARMS)},
            base_vel=self.base_vel[k].copy(), lift=float(self.lift[k]), head=self.head[k].copy(),
        )


def chunk_targets(chunk: np.ndarray, pose: dict[str, tuple[np.ndarray, np.ndarray]], mask: np.ndarray,
                  lift: float = 0.0, head: np.ndarray | None = None) -> ChunkTargets:
    """(K, 26) chunk-relative actions + the EE poses at the observation tick -> absolute targets.

    Dimensions the robot lacks (``mask`` False) keep the current ``lift`` / ``head`` and zero base speed.
    """
    c = np.asarray(chunk, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != A.ACTION_DIM or c.shape[0] < 1:
        raise SimError(f"a chunk must be (K >= 1, {A.ACTION_DIM}), got {c.shape}")
    rows = [A.action_to_target(np.where(mask, r, 0.0), pose) for r in c]
    head = np.zeros(2) if head is None else np.asarray(head, dtype=float)
    return ChunkTargets(
        pos=np.array([[r.arms[a].pos for a in A.ARMS] for r in rows]),
        rot=np.array([[r.arms[a].rot for a in A.ARMS] for r in rows]),
        gripper=c[:, [A.LEFT_GRIP, A.RIGHT_GRIP]].copy(),
        base_vel=np.where(mask[A.BASE_VEL], c[:, A.BASE_VEL], 0.0),
        lift=c[:, A.LIFT].copy() if mask[A.LIFT] else np.full(len(c), float(lift)),
        head=c[:, A.HEAD].copy() if mask[A.HEAD].all() else np.tile(head, (len(c), 1)),
    )


def check_chunk(chunk: np.ndarray, frame: int) -> Fault | None:
    """NaN / inf anywhere in the raw (K, 26) chunk."""
    bad = ~np.isfinite(np.asarray(chunk, dtype=np.float64))
    if bad.any():
        dims = sorted({A.ACTION_NAMES[j] for j in np.flatnonzero(bad.any(0))})
        return Fault("non_finite", f"predicted chunk has NaN/inf in {dims}", frame)
    return None


def _range_fault(kind: str, values: np.ndarray, lo: float, hi: float, tol: float, frame: int) -> Fault | None:
    if values.size and (values.min() < lo - tol or values.max() > hi + tol):
        return Fault(kind, f"{kind} target {values.min():.3f}..{values.max():.3f} outside [{lo:.3f}, {hi:.3f}]", frame)
    return None


def check_targets(t: ChunkTargets, limits: SafetyLimits, frame: int) -> Fault | None:
    """The first limit the chunk's absolute targets break, or None; in-tolerance overshoots are clipped in place."""
    lo, hi = np.asarray(limits.workspace_lo), np.asarray(limits.workspace_hi)
    outside = (t.pos < lo) | (t.pos > hi)  # (K, 2, 3)
    if outside.any():
        k, i, _ = np.argwhere(outside)[0]
        p = np.round(t.pos[k, i], 3).tolist()
        return Fault("workspace", f"{A.ARMS[i]} EE target {p} at row {k} leaves the workspace box "
                                  f"{np.round(lo, 2).tolist()}..{np.round(hi, 2).tolist()} (base frame, m)", frame)
    fault = _range_fault("gripper", t.gripper, 0.0, 1.0, limits.tolerance, frame)
    if limits.lift_range is not None:
        fault = fault or _range_fault("lift", t.lift, *limits.lift_range, 0.02, frame)
    for j, r in enumerate(limits.head_ranges):
        fault = fault or _range_fault("head", t.head[:, j], *r, 0.05, frame)
    lin = np.linalg.norm(t.base_vel[:, :2], axis=1)
    if fault is None and (lin.max() > limits.max_base_linear or np.abs(t.base_vel[:, 2]).max() > limits.max_base_angular):
        fault = Fault("base_velocity", f"base speed {lin.max():.2f} m/s / yaw rate {np.abs(t.base_vel[:, 2]).max():.2f} "
                                       f"rad/s above {limits.max_base_linear} / {limits.max_base_angular}", frame)
    if fault is None:
        np.clip(t.gripper, 0.0, 1.0, out=t.gripper)
        if limits.lift_range is not None:
            np.clip(t.lift, *limits.lift_range, out=t.lift)
        for j, r in enumerate(limits.head_ranges):
            np.clip(t.head[:, j], *r, out=t.head[:, j])
    return fault


def hold_target(env) -> A.WholeBodyTarget:
    """Hold still where the robot is now: measured EE poses and gripper openings, zero base velocity."""
    v = env.view
    return A.WholeBodyTarget(
        arms={arm: A.EETarget(*v.ee_pose_base(arm), v.gripper_opening(arm)) for arm in A.ARMS},
        base_vel=np.zeros(3), lift=v.lift_height(), head=v.head_angles(),
    )
