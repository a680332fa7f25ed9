"""Safety checks on predicted action chunks, and the hold-still target used when one fails.

Safety that protects without paralysing: only what is dangerous or meaningless rejects a chunk —
NaN/inf entries, or an EE target far outside the workspace box (robot-base frame, around the arm
mounts). What is safe to saturate is saturated: gripper openings to [0, 1], lift and head targets to
their joint ranges, base speeds to their limits, and EE targets a little outside the box are
projected onto it; :class:`Verdict` says what was clipped and by how much. A rejected chunk, a
policy worker that stops answering or dies, all end in the same place: the robot holds its current
EE poses with zero base velocity, and a :class:`Fault` says why.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim import action_space as A
from sim.errors import SimError

FAULT_KINDS = ("non_finite", "workspace", "timeout", "worker_died", "worker_error", "executor")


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
    projection: float = 0.1  # [m] EE targets this far outside the box are projected onto it, farther rejected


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
            arms={
                arm: A.EETarget(self.pos[k, i].copy(), self.rot[k, i].copy(), float(self.gripper[k, i]))
                for i, arm in enumerate(A.ARMS)
            },
            base_vel=self.base_vel[k].copy(),
            lift=float(self.lift[k]),
            head=self.head[k].copy(),
        )


def chunk_targets(
    chunk: np.ndarray,
    pose: dict[str, tuple[np.ndarray, np.ndarray]],
    mask: np.ndarray,
    lift: float = 0.0,
    head: np.ndarray | None = None,
) -> ChunkTargets:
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


@dataclass
class Verdict:
    """What :func:`check_targets` did to a chunk: the fault that rejects it, or what it clipped."""

    fault: Fault | None = None
    clipped: dict[str, float] = field(default_factory=dict)  # kind -> largest correction (m, 1, rad, m/s)

    @property
    def ok(self) -> bool:
        return self.fault is None


def _saturate(values: np.ndarray, lo: float, hi: float) -> float:
    """Clip ``values`` into [lo, hi] in place; returns the largest amount clipped (0 when none)."""
    if not values.size:
        return 0.0
    over = float(max(lo - values.min(), values.max() - hi, 0.0))
    np.clip(values, lo, hi, out=values)
    return over


def check_targets(t: ChunkTargets, limits: SafetyLimits, frame: int) -> Verdict:
    """Reject what is dangerous or meaningless, saturate what is safe to saturate (in place).

    EE targets within ``limits.projection`` of the workspace box are projected onto it; one farther
    out rejects the chunk (the message says how far). Gripper openings, lift and head targets and
    base speeds are clipped to their ranges: a regression head trained on targets at a range's ends
    overshoots them, and a saturated opening or speed is exactly what the robot would do anyway.
    """
    lo, hi = np.asarray(limits.workspace_lo), np.asarray(limits.workspace_hi)
    proj = np.clip(t.pos, lo, hi)
    dist = np.linalg.norm(t.pos - proj, axis=-1)  # (K, 2)
    if dist.max() > limits.projection:
        k, i = np.unravel_index(int(dist.argmax()), dist.shape)
        p = np.round(t.pos[k, i], 3).tolist()
        return Verdict(
            Fault(
                "workspace",
                f"{A.ARMS[i]} EE target {p} at row {k} is {dist[k, i]:.3f} m outside the "
                f"workspace box {np.round(lo, 2).tolist()}..{np.round(hi, 2).tolist()} "
                f"(base frame; up to {limits.projection} m is projected)",
                frame,
            )
        )
    clipped = {"workspace": float(dist.max())}
    t.pos[:] = proj
    clipped["gripper"] = _saturate(t.gripper, 0.0, 1.0)
    if limits.lift_range is not None:
        clipped["lift"] = _saturate(t.lift, *limits.lift_range)
    for j, r in enumerate(limits.head_ranges):
        clipped["head"] = max(clipped.get("head", 0.0), _saturate(t.head[:, j], *r))
    clipped["base_velocity"] = _clip_base(t.base_vel, limits)
    return Verdict(None, {k: round(v, 4) for k, v in clipped.items() if v > 0.0})


def _clip_base(base_vel: np.ndarray, limits: SafetyLimits) -> float:
    """Scale planar speeds down to ``max_base_linear`` and clip the yaw rate (in place)."""
    lin = np.linalg.norm(base_vel[:, :2], axis=1)  # (K,)
    scale = np.minimum(1.0, limits.max_base_linear / np.maximum(lin, 1e-12))
    over = float(max((lin - limits.max_base_linear).max(initial=0.0), 0.0))
    base_vel[:, :2] *= scale[:, None]
    return max(over, _saturate(base_vel[:, 2], -limits.max_base_angular, limits.max_base_angular))


def hold_target(env) -> A.WholeBodyTarget:
    """Hold still where the robot is now: measured EE poses and gripper openings, zero base velocity."""
    v = env.view
    return A.WholeBodyTarget(
        arms={arm: A.EETarget(*v.ee_pose_base(arm), v.gripper_opening(arm)) for arm in A.ARMS},
        base_vel=np.zeros(3),
        lift=v.lift_height(),
        head=v.head_angles(),
    )
