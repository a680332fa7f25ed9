"""Whole-body expert building blocks for the mobile robot: drive the base, raise the lift, point the head.

A :class:`WholeBodyExpert` runs a list of *stages* one after another. A stage drives the body
(:class:`Drive`, :class:`Lift`, :class:`Look`), runs arm scripts (:class:`Arms`, made of
:mod:`sim.tasks.primitives` segments), or several of these at once (:class:`Together`). Between
stages everything holds: arm setpoints stay put in the base frame (so the arms ride along with the
base), the lift and head keep their last command, the base gets zero velocity. Everything goes out
through the 26-D action: base velocity in the base frame, absolute lift height and head angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from sim.action_space import ARMS, EETarget, WholeBodyTarget, target_to_action
from sim.tasks.base import Expert, SimError
from sim.tasks.primitives import ArmContext, Segment, Setpoint

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

Pose2 = tuple[float, float, float]  # world x, y, yaw of the base
Pose2Spec = Pose2 | Callable[["SimView"], Pose2]
PointSpec = Sequence[float] | Callable[["SimView"], np.ndarray]


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def base_pose2(view: "SimView") -> Pose2:
    pos, _ = view.base_pose()
    return float(pos[0]), float(pos[1]), view.base_yaw()


def standoff_pose(target_xy: Sequence[float], facing: float, distance: float) -> Pose2:
    """The base pose ``distance`` behind a world point, facing it along world yaw ``facing``."""
    return (
        float(target_xy[0] - distance * np.cos(facing)),
        float(target_xy[1] - distance * np.sin(facing)),
        float(facing),
    )


# --- head geometry -----------------------------------------------------------------------------------


def camera_ray(view: "SimView", camera: str, point_world: Sequence[float]) -> np.ndarray:
    """(3,) the point in the camera frame (MuJoCo cameras look along -z, y up)."""
    cam = view.data.cam(camera)
    rot = cam.xmat.reshape(3, 3)
    return rot.T @ (np.asarray(point_world, dtype=float) - cam.xpos)


def project(view: "SimView", camera: str, point_world: Sequence[float]) -> tuple[np.ndarray, bool]:
    """Normalised image coordinates (u, v) in [-1, 1] across the image (u right, v up) and whether the
    point is in front of the camera. ``|u|, |v| <= 1`` is inside a square image's field of view."""
    p = camera_ray(view, camera, point_world)
    depth = -float(p[2])
    if depth <= 1e-6:
        return np.array([np.inf, np.inf]), False
    half = np.tan(np.deg2rad(view.model.cam(camera).fovy[0]) / 2)
    return np.array([p[0] / depth / half, p[1] / depth / half]), True


def in_view(view: "SimView", camera: str, point_world: Sequence[float], extent: float = 1.0) -> bool:
    """Whether a point projects within ``extent`` (1 = the image border) of the image centre."""
    uv, front = project(view, camera, point_world)
    return front and bool(np.all(np.abs(uv) <= extent))


def head_angles_to(view: "SimView", point_world: Sequence[float], camera: str = "head") -> np.ndarray:
    """(2,) pan, tilt that centre a world point in the head camera, corrected from the current view.

    The camera sits a few centimetres off the pan/tilt axes, so instead of solving the head's
    geometry this turns pan and tilt by the point's angular offset from the optical axis; re-aimed
    every tick (as :class:`Look` does) it converges on the point.
    """
    pan, tilt = (float(a) for a in view.head_angles())
    p = camera_ray(view, camera, point_world)
    depth = -float(p[2])
    if depth <= 1e-6:
        # Behind the camera: swing the pan towards the point first.
        rel = view.to_base(np.asarray(point_world, dtype=float))
        return np.array([float(np.arctan2(rel[1], rel[0])), tilt])
    # Angles of the point off the optical axis, horizontally and vertically.
    du = float(np.arctan2(p[0], depth))
    dv = float(np.arctan2(p[1], depth))
    # Positive pan turns the view left (image u decreases); positive tilt looks down (v increases).
    return np.array([pan - du, tilt - dv])


# --- stages ------------------------------------------------------------------------------------------


@dataclass
class BodyState:
    """The expert's whole-body command, carried across stages."""

    arms: dict[str, Setpoint]
    home: dict[str, Setpoint]
    lift: float
    head: np.ndarray  # (2,)
    base_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    dt: float = 0.0  # sim time since the previous control tick (0 on the first)


class Stage:
    """One step of a whole-body plan: ``start`` once, then ``tick`` until it returns True."""

    def start(self, view: "SimView", state: BodyState) -> None:
        self.t0 = float(view.time)

    def tick(self, view: "SimView", state: BodyState) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def elapsed(self, view: "SimView") -> float:
        return float(view.time) - self.t0


@dataclass
class Drive(Stage):
    """Drive the base to a world pose (x, y, yaw) with a saturated proportional law, then stop.

    The velocity is commanded in the base frame, as the 26-D action wants. The goal may be a callable,
    resolved when the stage starts.
    """

    goal: Pose2Spec
    speed: float = 0.3  # m/s
    turn_rate: float = 0.6  # rad/s
    gain: float = 2.0  # 1/s
    tol: float = 0.01
    yaw_tol: float = 0.015
    timeout: float = 20.0

    def start(self, view: "SimView", state: BodyState) -> None:
        super().start(view, state)
        self._goal = self.goal(view) if callable(self.goal) else tuple(float(g) for g in self.goal)

    def tick(self, view: "SimView", state: BodyState) -> bool:
        x, y, yaw = base_pose2(view)
        gx, gy, gyaw = self._goal
        err_w = np.array([gx - x, gy - y])
        c, s = np.cos(yaw), np.sin(yaw)
        err_b = np.array([c * err_w[0] + s * err_w[1], -s * err_w[0] + c * err_w[1]])
        err_yaw = wrap_angle(gyaw - yaw)
        v = self.gain * err_b
        n = float(np.linalg.norm(v))
        if n > self.speed:
            v *= self.speed / n
        w = float(np.clip(self.gain * err_yaw, -self.turn_rate, self.turn_rate))
        arrived = float(np.linalg.norm(err_w)) < self.tol and abs(err_yaw) < self.yaw_tol
        slow = float(np.linalg.norm(view.base_velocity()[:2])) < 0.02
        if (arrived and slow) or self.elapsed(view) > self.timeout:
            state.base_vel = np.zeros(3)
            return True
        state.base_vel = np.array([v[0], v[1], w])
        return False


@dataclass
class Lift(Stage):
    """Ramp the lift to ``height`` (metres above its lowest position) and wait until it is there.

    The arms are mounted on the lift, so their base-frame setpoints move up and down with it: the
    arms ride along instead of the IK holding the grippers at a fixed height.
    """

    height: float
    speed: float = 0.15  # m/s
    tol: float = 0.004
    timeout: float = 6.0

    def start(self, view: "SimView", state: BodyState) -> None:
        super().start(view, state)
        lo, hi = view.robot.lift_range
        if not lo <= self.height <= hi:
            raise SimError(f"lift height {self.height} is outside the robot's range [{lo}, {hi}]")

    def tick(self, view: "SimView", state: BodyState) -> bool:
        step = self.speed * state.dt
        delta = float(np.clip(self.height - state.lift, -step, step))
        state.lift = float(state.lift + delta)
        for sp in state.arms.values():
            sp.pos = sp.pos + np.array([0.0, 0.0, delta])
        return (abs(view.lift_height() - self.height) < self.tol and state.lift == self.height) or (
            self.elapsed(view) > self.timeout
        )


@dataclass
class Look(Stage):
    """Turn the head to fixed (pan, tilt), or to centre a world point (``at``) in the head camera.

    With ``at`` the angles are re-aimed every tick from the current image, so the head converges on
    the point even though the camera sits off its axes; ``tol`` is in normalised image units then.
    """

    angles: Sequence[float] | None = None
    at: PointSpec | None = None
    rate: float = 1.0  # rad/s
    tol: float = 0.02
    timeout: float = 5.0

    def start(self, view: "SimView", state: BodyState) -> None:
        super().start(view, state)
        if (self.angles is None) == (self.at is None):
            raise SimError("Look needs exactly one of angles= or at=")

    def tick(self, view: "SimView", state: BodyState) -> bool:
        if self.at is not None:
            point = self.at(view) if callable(self.at) else np.asarray(self.at, dtype=float)
            goal = head_angles_to(view, point)
        else:
            goal = np.asarray(self.angles, dtype=float)
        lo = np.array([r[0] for r in view.robot.head_ranges])
        hi = np.array([r[1] for r in view.robot.head_ranges])
        goal = np.clip(goal, lo, hi)
        step = self.rate * state.dt
        state.head = state.head + np.clip(goal - state.head, -step, step)
        if self.elapsed(view) > self.timeout:
            return True
        if self.at is not None:
            uv, front = project(view, "head", point)
            return front and float(np.max(np.abs(uv))) < self.tol
        return bool(np.all(np.abs(np.asarray(view.head_angles()) - goal) < self.tol))


@dataclass
class Arms(Stage):
    """Run per-arm segment scripts concurrently until every listed arm has finished its script."""

    scripts: dict[str, list[Segment]]

    def start(self, view: "SimView", state: BodyState) -> None:
        super().start(view, state)
        unknown = set(self.scripts) - set(ARMS)
        if unknown:
            raise SimError(f"scripts for unknown arms {sorted(unknown)}; valid: {list(ARMS)}")
        self._queues = {arm: list(segs) for arm, segs in self.scripts.items()}
        self._current: dict[str, Segment | None] = {arm: None for arm in self.scripts}

    def tick(self, view: "SimView", state: BodyState) -> bool:
        for arm, queue in self._queues.items():
            ctx = ArmContext(view, arm, state.arms[arm], state.home[arm])
            for _ in range(8):  # instantaneous segments may finish in one tick
                if self._current[arm] is None:
                    if not queue:
                        break
                    self._current[arm] = queue.pop(0)
                    self._current[arm].start(ctx)
                if not self._current[arm].tick(ctx):
                    break
                self._current[arm] = None
        return all(not q and self._current[a] is None for a, q in self._queues.items())


@dataclass
class Together(Stage):
    """Several stages at once (e.g. drive while raising the lift); done when all are."""

    stages: Sequence[Stage]

    def start(self, view: "SimView", state: BodyState) -> None:
        super().start(view, state)
        self._done = [False] * len(self.stages)
        for s in self.stages:
            s.start(view, state)

    def tick(self, view: "SimView", state: BodyState) -> bool:
        for i, s in enumerate(self.stages):
            if not self._done[i]:
                self._done[i] = s.tick(view, state)
        return all(self._done)


@dataclass
class Deferred(Stage):
    """A stage built from the scene when it starts (e.g. a pick planned after the base has driven up)."""

    build: Callable[["SimView"], Stage]

    def start(self, view: "SimView", state: BodyState) -> None:
        super().start(view, state)
        self._inner = self.build(view)
        self._inner.start(view, state)

    def tick(self, view: "SimView", state: BodyState) -> bool:
        return self._inner.tick(view, state)


class WholeBodyExpert(Expert):
    """Runs ``stages`` (built from the scene on the first tick by ``plan``) one after another."""

    def __init__(self, plan: Callable[["SimView"], Sequence[Stage]]):
        self._plan = plan
        self._stages: list[Stage] | None = None
        self._state: BodyState | None = None
        self._current: Stage | None = None
        self._last_time: float | None = None

    def _init(self, view: "SimView") -> None:
        arms = {}
        for arm in ARMS:
            pos, rot = view.ee_pose_base(arm)
            arms[arm] = Setpoint(
                np.array(pos, dtype=float), np.array(rot, dtype=float), float(view.gripper_opening(arm))
            )
        self._state = BodyState(
            arms=arms,
            home={a: sp.copy() for a, sp in arms.items()},
            lift=float(view.lift_height()),
            head=np.asarray(view.head_angles(), dtype=float).copy(),
        )
        self._stages = list(self._plan(view))

    def act(self, view: "SimView") -> np.ndarray:
        if self._state is None:
            self._init(view)
        assert self._state is not None and self._stages is not None
        self._state.base_vel = np.zeros(3)
        now = float(view.time)
        self._state.dt = 0.0 if self._last_time is None else max(0.0, now - self._last_time)
        self._last_time = now
        for _ in range(8):  # instantaneous stages may finish in one tick
            if self._current is None:
                if not self._stages:
                    break
                self._current = self._stages.pop(0)
                self._current.start(view, self._state)
            if not self._current.tick(view, self._state):
                break
            self._current = None
        st = self._state
        cur = {arm: tuple(np.asarray(x, dtype=float) for x in view.ee_pose_base(arm)) for arm in ARMS}
        target = WholeBodyTarget(
            arms={arm: EETarget(sp.pos, sp.rot, sp.gripper) for arm, sp in st.arms.items()},
            base_vel=st.base_vel,
            lift=st.lift,
            head=st.head,
        )
        return target_to_action(target, cur, view.robot.dof_mask)

    @property
    def done(self) -> bool:
        return self._stages is not None and not self._stages and self._current is None
