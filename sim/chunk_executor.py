"""Streams action chunks to the robot through ruckig, so seams between chunks stay smooth.

What is smoothed, one ruckig ``Ruckig(17, dt)`` in position control:

    per arm  xyz (3) + rotation vector (3) relative to a reference orientation + gripper (1)
    lift (1), head pan / tilt (2)

and a second ``Ruckig(3, dt)`` in velocity control for the base (vx, vy, wz). Every control tick
the target is the chunk row one tick ahead with the chunk's own finite-difference velocity
(clamped below the limit: ruckig rejects target velocities beyond it), then
``otg.update(inp, out); out.pass_to_input(inp)``: a jerk-limited motion that follows the chunk.

Why one row ahead, measured on the same checkpoints and 20 held-out layouts at 0.1 s latency
(``lookahead`` 0 / 1 / 2): pot_lid 40.0 / **52.0** / 52.5% and 57.5 / **61.5** / 59.0% (two runs),
switch_pressing 74.5 / **80.5** / 70.5%. Aiming at the tick's own row keeps a demo's timing exactly:
a replayed pot_lid demo then covers the pot at latency 0 too (dataset-replay oracle 100% instead of
50%: one row ahead, each re-plan anchors on a pose that leads the demo's, and in open loop the lead
adds up until the lid is lost). Trained policies correct that in closed loop, and they lose more
without the lead than the replay gains, so the lead stays.

Each coordinate follows its own row on its own (``Synchronization.No``). Ruckig's default makes
every coordinate arrive together, at the pace of the slowest: a gripper closing mid-motion (every
grasp) held the arm back by up to ~60 mm (``test_a_gripper_closing_mid_motion_does_not_hold_the_arm_back``).

The rotation coordinates are ``r = log(R R_ref^T)``. When a chunk starts, ``R_ref`` is moved to the
current smoothed orientation (``r = 0``) and the rotational velocity / acceleration are re-expressed
with the SO(3) left Jacobian (``omega = J_l(r) r_dot``), so coordinates stay small and continuous
whatever the absolute orientation. ``smooth=False`` executes the chunk rows as they are (raw), for
comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import ruckig
from scipy.spatial.transform import Rotation

from sim import action_space as A
from sim.errors import SimError
from sim.safety import ChunkTargets

NPOS = 17  # 2 x (3 + 3 + 1) + lift + 2 head


@dataclass(frozen=True)
class AxisLimits:
    velocity: float
    acceleration: float
    jerk: float


@dataclass(frozen=True)
class ExecutorLimits:
    # Stiff enough to follow a demo's own motion: at (0.6 m/s, 6 m/s^2, 120 m/s^3) the smoothed path
    # rounded off a switch press's turnaround and replayed demos scored 77% of their progress (100%
    # raw); at these limits both score 100% (benchmarks/oracles.py --replay). Seams stay jerk-limited.
    position: AxisLimits = field(default_factory=lambda: AxisLimits(1.0, 20.0, 1000.0))  # EE xyz [m]
    rotation: AxisLimits = field(default_factory=lambda: AxisLimits(4.0, 60.0, 3000.0))  # EE rotation [rad]
    # The scripted experts step their gripper (the fingers' actuator sets how fast they close); at
    # (3, 40, 800) the smoothed opening took ~10 ticks to close and grasps slipped.
    gripper: AxisLimits = field(default_factory=lambda: AxisLimits(12.0, 160.0, 3200.0))  # opening [1]
    lift: AxisLimits = field(default_factory=lambda: AxisLimits(0.3, 2.0, 40.0))  # [m]
    head: AxisLimits = field(default_factory=lambda: AxisLimits(2.0, 15.0, 300.0))  # [rad]
    base_linear: AxisLimits = field(default_factory=lambda: AxisLimits(0.5, 1.5, 20.0))  # [m/s] ...
    base_angular: AxisLimits = field(default_factory=lambda: AxisLimits(1.0, 4.0, 40.0))  # [rad/s] ...

    def position_dofs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(17,) velocity, acceleration and jerk limits in the smoothed-vector layout."""
        arm = [self.position] * 3 + [self.rotation] * 3 + [self.gripper]
        axes = arm + arm + [self.lift, self.head, self.head]
        return tuple(np.array([getattr(a, k) for a in axes]) for k in ("velocity", "acceleration", "jerk"))

    def base_dofs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        axes = [self.base_linear, self.base_linear, self.base_angular]
        return tuple(np.array([getattr(a, k) for a in axes]) for k in ("velocity", "acceleration", "jerk"))


VELOCITY_MARGIN = 0.95  # target velocities are clamped to this share of the limit
EPS = 1e-9  # offsets / velocities below this are float noise


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def left_jacobian(r: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: the spatial angular velocity of ``exp(r) R_ref`` is ``J_l(r) r_dot``."""
    theta = float(np.linalg.norm(r))
    k = _skew(r)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * k
    return np.eye(3) + (1 - np.cos(theta)) / theta**2 * k + (theta - np.sin(theta)) / theta**3 * (k @ k)


def _log(rot: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(rot).as_rotvec()


def _exp(r: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(r).as_matrix()


class ChunkExecutor:
    def __init__(
        self, fps: float, limits: ExecutorLimits = ExecutorLimits(), smooth: bool = True, lookahead: int = 1
    ) -> None:
        if fps <= 0:
            raise SimError(f"fps must be positive, got {fps}")
        self.fps, self.dt = float(fps), 1.0 / fps
        self.limits, self.smooth, self.lookahead = limits, smooth, int(lookahead)
        self.otg = ruckig.Ruckig(NPOS, self.dt)
        self.inp, self.out = ruckig.InputParameter(NPOS), ruckig.OutputParameter(NPOS)
        self.inp.max_velocity, self.inp.max_acceleration, self.inp.max_jerk = (list(x) for x in limits.position_dofs())
        self.inp.synchronization = ruckig.Synchronization.No
        self._vmax = limits.position_dofs()[0] * VELOCITY_MARGIN
        self.base_otg = ruckig.Ruckig(3, self.dt)
        self.base_inp, self.base_out = ruckig.InputParameter(3), ruckig.OutputParameter(3)
        self.base_inp.control_interface = ruckig.ControlInterface.Velocity
        bv, ba, bj = limits.base_dofs()
        self.base_inp.max_velocity, self.base_inp.max_acceleration, self.base_inp.max_jerk = (
            list(bv),
            list(ba),
            list(bj),
        )
        self._base_vmax = bv * VELOCITY_MARGIN
        self.ref = np.stack([np.eye(3)] * 2)  # (2, 3, 3) rotation reference per arm
        self.chunk: ChunkTargets | None = None
        self.cursor = 0
        self._last: A.WholeBodyTarget | None = None

    # -- state -----------------------------------------------------------------------------------

    def reset(self, target: A.WholeBodyTarget) -> None:
        """Start at rest at ``target`` (the robot's current pose) with no chunk."""
        self.ref = np.stack([np.asarray(target.arms[a].rot, dtype=float) for a in A.ARMS])
        x = self._vector(target, self.ref)
        self.inp.current_position, self.inp.current_velocity, self.inp.current_acceleration = (
            list(x),
            [0.0] * NPOS,
            [0.0] * NPOS,
        )
        self.base_inp.current_position = [0.0] * 3
        self.base_inp.current_velocity = list(np.asarray(target.base_vel, dtype=float))
        self.base_inp.current_acceleration = [0.0] * 3
        self.chunk, self.cursor, self._last = None, 0, target

    @staticmethod
    def _vector(t: A.WholeBodyTarget, ref: np.ndarray) -> np.ndarray:
        """(17,) smoothed coordinates of an absolute target against the rotation references."""
        parts = []
        for i, arm in enumerate(A.ARMS):
            e = t.arms[arm]
            parts += [np.asarray(e.pos, dtype=float), _log(np.asarray(e.rot) @ ref[i].T), [float(e.gripper)]]
        parts += [[float(t.lift)], np.asarray(t.head, dtype=float)]
        return np.concatenate(parts)

    def _rebase(self) -> None:
        """Move the rotation references to the current smoothed orientations (r = 0)."""
        x = np.array(self.inp.current_position)
        v = np.array(self.inp.current_velocity)
        a = np.array(self.inp.current_acceleration)
        for i in range(2):
            s = slice(7 * i + 3, 7 * i + 6)
            jac = left_jacobian(x[s])
            self.ref[i] = _exp(x[s]) @ self.ref[i]
            x[s], v[s], a[s] = 0.0, jac @ v[s], jac @ a[s]
        self.inp.current_position, self.inp.current_velocity, self.inp.current_acceleration = list(x), list(v), list(a)

    def set_chunk(self, chunk: ChunkTargets, start: int = 0) -> None:
        """Follow ``chunk`` from row ``start`` (rows before it are already in the past: latency)."""
        if len(chunk) == 0:
            raise SimError("cannot execute an empty chunk")
        self.chunk = chunk
        self.cursor = int(np.clip(start, 0, len(chunk) - 1))
        if self.smooth:
            self._rebase()

    @property
    def remaining(self) -> int:
        """Chunk rows not executed yet (0: the executor holds the last row)."""
        return 0 if self.chunk is None else max(0, len(self.chunk) - self.cursor)

    # -- ticking ---------------------------------------------------------------------------------

    def _targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position target (17,), its velocity (17,) and the base velocity target (3,)."""
        c = self.chunk
        k = min(self.cursor + self.lookahead, len(c) - 1)
        x = self._vector(c.row(k), self.ref)
        if k + 1 < len(c):
            v = (self._vector(c.row(k + 1), self.ref) - x) * self.fps
        else:
            v = np.zeros(NPOS)  # the chunk ends here: arrive at rest
        return x, np.clip(v, -self._vmax, self._vmax), np.clip(c.base_vel[k], -self._base_vmax, self._base_vmax)

    def step(self) -> A.WholeBodyTarget:
        """The target to command this tick; advances along the chunk (holds its last row when done)."""
        if self.chunk is None:
            if self._last is None:
                raise SimError("ChunkExecutor.step before reset(): it needs the robot's starting pose")
            return self._last
        if not self.smooth:
            target = self.chunk.row(min(self.cursor, len(self.chunk) - 1))
        else:
            target = self._smoothed()
        self.cursor = min(self.cursor + 1, len(self.chunk))
        self._last = target
        return target

    def _smoothed(self) -> A.WholeBodyTarget:
        x, v, base_v = self._targets()
        # Sub-nanometre offsets and velocities (float noise of a robot at rest) make ruckig's time
        # synchronisation fail: snap them to the current state.
        cur = np.array(self.inp.current_position)
        x = np.where(np.abs(x - cur) < EPS, cur, x)
        v = np.where(np.abs(v) < EPS, 0.0, v)
        self.inp.current_velocity = list(
            np.where(np.abs(self.inp.current_velocity) < EPS, 0.0, self.inp.current_velocity)
        )
        self.inp.current_acceleration = list(
            np.where(np.abs(self.inp.current_acceleration) < EPS, 0.0, self.inp.current_acceleration)
        )
        self.inp.target_position, self.inp.target_velocity = list(x), list(v)
        self.inp.target_acceleration = [0.0] * NPOS
        try:
            result = self.otg.update(self.inp, self.out)
        except ruckig.RuckigError as exc:  # a problem its solver could not handle
            raise SimError(f"ruckig could not follow the chunk ({str(exc).strip()[:200]})") from None
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise SimError(f"ruckig could not follow the chunk ({result}); target {np.round(x, 3).tolist()}")
        self.out.pass_to_input(self.inp)
        self.base_inp.target_velocity, self.base_inp.target_acceleration = list(base_v), [0.0] * 3
        result = self.base_otg.update(self.base_inp, self.base_out)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise SimError(f"ruckig could not follow the base velocity ({result})")
        self.base_out.pass_to_input(self.base_inp)
        return self._target_of(np.array(self.out.new_position), np.array(self.base_out.new_velocity))

    def _target_of(self, x: np.ndarray, base_vel: np.ndarray) -> A.WholeBodyTarget:
        arms = {}
        for i, arm in enumerate(A.ARMS):
            o = 7 * i
            arms[arm] = A.EETarget(
                x[o : o + 3].copy(), _exp(x[o + 3 : o + 6]) @ self.ref[i], float(np.clip(x[o + 6], 0, 1))
            )
        return A.WholeBodyTarget(arms=arms, base_vel=base_vel, lift=float(x[14]), head=x[15:17].copy())
