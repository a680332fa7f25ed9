"""Building blocks of scripted experts: per-arm scripts of end-effector waypoints, run through the 26-D action.

An expert is a queue of :class:`Segment` per arm. Every tick each arm's current segment moves that
arm's absolute *setpoint* (position, rotation, gripper opening in the robot-base frame); the action
is the difference between the setpoint and the arm's measured pose (``sim.action_space``), so a
controller that adds the action to the measured pose recovers the setpoint exactly. Setpoints move
at bounded speed, which keeps the recorded actions small and smooth like a teleoperator's.

Segments:

* :class:`Move` — go to a pose (targets may be callables of the view, resolved when the segment starts,
  so a pick aims at where the object *is*), then wait until the arm is there or a timeout passes.
* :class:`Grip` — set the gripper opening and hold still for a while.
* :class:`Wait` — hold still until a condition holds (e.g. the other arm finished) or a timeout.
* :class:`Home` — back to the pose the arm had when the expert started (the rubric's "retract");
  :class:`Ready` — a gripper-down pose below it, where top-down work starts and idle arms wait.

:func:`pick` and :func:`place` expand to the usual segment lists. A *plan* is a list of steps, each
``(arm, segments)`` or ``{arm: segments}``, run one after another by :func:`in_turns`;
:class:`PlannedExpert` builds its plan from the scene on the first tick, and :func:`transfer_plan`
moves an object with whichever arm reaches (or relays it across the table between the two).
"""

from __future__ import annotations

import abc
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Sequence, Union

import numpy as np

from sim.action_space import ARMS, EETarget, WholeBodyTarget, target_to_action
from sim.errors import SimError
from sim.rotations import axis_angle_to_matrix, rotation_angle
from sim.tasks.base import Expert

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

PosSpec = Union[np.ndarray, Callable[["SimView"], np.ndarray]]
RotSpec = Union[np.ndarray, Callable[["SimView"], np.ndarray], None]

OPEN = 1.0
CLOSED = 0.0


# --- orientations ------------------------------------------------------------------------------------


def top_down_rot(yaw: float) -> np.ndarray:
    """(3, 3) EE orientation (base frame) pointing the gripper straight down, fingers closing along ``yaw``.

    The EE frame follows the ViperX ``gripper_link`` convention: x is the approach axis (out of the
    palm), y the axis along which the fingers close.
    """
    approach = np.array([0.0, 0.0, -1.0])
    close_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return np.column_stack([approach, close_axis, np.cross(approach, close_axis)])


def pitched_rot(azimuth: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """(3, 3) EE orientation with the approach axis along ``azimuth`` (base yaw), tilted down by ``pitch``.

    ``pitch = pi/2`` is straight down; ``roll`` turns the fingers about the approach axis.
    """
    rz = axis_angle_to_matrix([0, 0, 1], azimuth)
    ry = axis_angle_to_matrix([0, 1, 0], pitch)
    rx = axis_angle_to_matrix([1, 0, 0], roll)
    return rz @ ry @ rx


def grasp_yaw(object_yaw: float, reference_yaw: float, symmetry: float = np.pi / 2) -> float:
    """The finger-closing yaw equivalent to ``object_yaw`` (mod ``symmetry``) nearest ``reference_yaw``.

    A box can be grasped across either pair of faces; choosing the one nearest the arm's natural wrist
    yaw keeps the wrist from winding up.
    """
    k = np.round((reference_yaw - object_yaw) / symmetry)
    return float(object_yaw + k * symmetry)


def _slerp(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    rel = r1 @ r0.T
    angle = rotation_angle(rel)
    if angle < 1e-9:
        return r1.copy()
    w = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    n = np.linalg.norm(w)
    if n < 1e-9:  # angle ~ pi: any perpendicular axis from the symmetric part
        sym = (rel + np.eye(3)) / 2
        axis = sym[:, int(np.argmax(np.diag(sym)))]
    else:
        axis = w / n
    return axis_angle_to_matrix(axis, s * angle) @ r0


# --- segments ----------------------------------------------------------------------------------------


@dataclass
class Setpoint:
    pos: np.ndarray  # (3,) base frame
    rot: np.ndarray  # (3, 3) base frame
    gripper: float

    def copy(self) -> "Setpoint":
        return Setpoint(self.pos.copy(), self.rot.copy(), self.gripper)


@dataclass
class ArmContext:
    """What a segment sees: the sim, which arm it drives, that arm's setpoint (mutable) and home pose."""

    view: "SimView"
    arm: str
    sp: Setpoint
    home: Setpoint


class Segment(abc.ABC):
    """One step of an arm's script. ``start`` is called once, then ``tick`` until it returns True."""

    def start(self, ctx: ArmContext) -> None:
        self.t0 = float(ctx.view.time)

    @abc.abstractmethod
    def tick(self, ctx: ArmContext) -> bool:
        """Advance ``ctx.sp`` by one control tick; True when this segment is finished."""


# A plan step: one arm's segments, or several arms' segments that run together.
Step = Union[tuple[str, Sequence[Segment]], dict[str, Sequence[Segment]]]
Plan = Sequence[Step]


def _resolve(spec, view: "SimView"):
    return spec(view) if callable(spec) else spec


@dataclass
class Move(Segment):
    """Move the setpoint to ``pos``/``rot`` (base frame) at bounded speed, then wait to arrive.

    ``rot=None`` keeps the current orientation, ``gripper=None`` the current opening. Finishes when the
    measured EE is within ``tol`` of the target (and the setpoint has arrived) or after ``timeout`` s.
    """

    pos: PosSpec
    rot: RotSpec = None
    gripper: float | None = None
    speed: float = 0.3  # m/s
    angular_speed: float = 2.0  # rad/s
    tol: float = 0.012
    timeout: float = 4.0

    def start(self, ctx: ArmContext) -> None:
        super().start(ctx)
        sp = ctx.sp
        self._from = sp.copy()
        self._pos = np.asarray(_resolve(self.pos, ctx.view), dtype=float)
        rot = _resolve(self.rot, ctx.view)
        self._rot = sp.rot.copy() if rot is None else np.asarray(rot, dtype=float)
        dist = float(np.linalg.norm(self._pos - self._from.pos))
        angle = rotation_angle(self._rot @ self._from.rot.T)
        self._duration = max(dist / self.speed, angle / self.angular_speed, 1e-6)
        if self.gripper is not None:
            sp.gripper = float(self.gripper)

    def tick(self, ctx: ArmContext) -> bool:
        sp = ctx.sp
        elapsed = float(ctx.view.time) - self.t0
        s = min(1.0, elapsed / self._duration)
        s_smooth = s * s * (3 - 2 * s)  # ease in/out: no velocity jump at the waypoints
        sp.pos = self._from.pos + s_smooth * (self._pos - self._from.pos)
        sp.rot = _slerp(self._from.rot, self._rot, s_smooth)
        if s < 1.0:
            return False
        cur, _ = ctx.view.ee_pose_base(ctx.arm)
        arrived = float(np.linalg.norm(np.asarray(cur) - self._pos)) < self.tol
        return arrived or elapsed > self._duration + self.timeout


@dataclass
class Grip(Segment):
    """Set the gripper opening and hold the pose for ``duration`` seconds (fingers need time to close)."""

    opening: float
    duration: float = 0.5

    def start(self, ctx: ArmContext) -> None:
        super().start(ctx)
        ctx.sp.gripper = float(self.opening)

    def tick(self, ctx: ArmContext) -> bool:
        return float(ctx.view.time) - self.t0 >= self.duration


@dataclass
class Wait(Segment):
    """Hold still until ``until(view)`` holds (or for ``timeout`` s; ``until=None`` waits the full time)."""

    until: Callable[["SimView"], bool] | None = None
    timeout: float = 1.0

    def tick(self, ctx: ArmContext) -> bool:
        if self.until is not None and self.until(ctx.view):
            return True
        return float(ctx.view.time) - self.t0 >= self.timeout


@dataclass
class Call(Segment):
    """Run ``fn(view)`` once (e.g. to record which object an arm now holds) and finish immediately."""

    fn: Callable[["SimView"], None]

    def tick(self, ctx: ArmContext) -> bool:
        self.fn(ctx.view)
        return True


@dataclass
class Home(Segment):
    """Move back to the arm's home pose (captured by the expert on its first tick).

    ``gripper=None`` restores the home opening too.
    """

    gripper: float | None = None
    speed: float = 0.3
    tol: float = 0.01
    timeout: float = 3.0

    def start(self, ctx: ArmContext) -> None:
        opening = ctx.home.gripper if self.gripper is None else self.gripper
        self._move = Move(
            ctx.home.pos.copy(), ctx.home.rot.copy(), opening, self.speed, tol=self.tol, timeout=self.timeout
        )
        self._move.start(ctx)

    def tick(self, ctx: ArmContext) -> bool:
        return self._move.tick(ctx)


@dataclass
class Ready(Segment):
    """Go to the "ready" pose: below the rest pose, gripper pointing straight down, fingers as at rest.

    Turning the gripper down here, before any sideways motion, is a pure wrist pitch; asking the IK for
    pitch and yaw at once lets it roll the forearm half a turn instead, leaving the wrist near its
    rotation limit for the rest of the episode.
    """

    drop: float = 0.15  # how far below the rest EE height
    gripper: float | None = None
    speed: float = 0.4

    def start(self, ctx: ArmContext) -> None:
        yaw = float(np.arctan2(ctx.home.rot[1, 1], ctx.home.rot[0, 1]))
        pos = ctx.home.pos - [0.0, 0.0, self.drop]
        self._move = Move(pos, top_down_rot(yaw), self.gripper, self.speed, angular_speed=2.5, tol=0.02, timeout=1.0)
        self._move.start(ctx)

    def tick(self, ctx: ArmContext) -> bool:
        return self._move.tick(ctx)


# --- scripts -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PickPlaceParams:
    """Geometry of a top-down pick-and-place, in metres (base frame z is up)."""

    hover: float = 0.09  # height above the grasp/release point for the approach and retreat
    grasp_dz: float = 0.0  # EE height above the object's reference point when the fingers close
    release_dz: float = 0.01  # extra height above the place point when the fingers open (a short drop)
    open_width: float = OPEN
    release_width: float = OPEN  # narrower keeps the fingers off neighbours when placing among other objects
    close_time: float = 0.45
    release_time: float = 0.3
    speed: float = 0.5
    descend_speed: float = 0.25
    grasp_tol: float = 0.008  # tighter than a transit waypoint: the fingers must straddle the object


def pick(grasp_pos: PosSpec, rot: RotSpec, p: PickPlaceParams = PickPlaceParams()) -> list[Segment]:
    """Approach from above with the gripper open, descend, close, lift straight up.

    ``grasp_pos`` is the object's reference point (base frame); the EE closes ``p.grasp_dz`` above it.
    """

    # The grasp point is resolved once, when the hover segment starts, and reused below so that the
    # descent is vertical even if the arm nudges the object on the way.
    cache: dict[str, np.ndarray] = {}

    def above_cached(view: "SimView") -> np.ndarray:
        cache["at"] = np.asarray(_resolve(grasp_pos, view), dtype=float) + [0.0, 0.0, p.grasp_dz]
        return cache["at"] + [0.0, 0.0, p.hover - p.grasp_dz]

    return [
        Move(above_cached, rot, gripper=p.open_width, speed=p.speed),
        Move(lambda v: cache["at"], None, speed=p.descend_speed, tol=p.grasp_tol),
        Grip(CLOSED, p.close_time),
        Move(lambda v: cache["at"] + [0.0, 0.0, p.hover], None, speed=p.descend_speed),
    ]


def place(place_pos: PosSpec, rot: RotSpec, p: PickPlaceParams = PickPlaceParams()) -> list[Segment]:
    """Carry to above ``place_pos`` (where the object's reference point should end up), lower, open, rise."""
    cache: dict[str, np.ndarray] = {}

    def above(view: "SimView") -> np.ndarray:
        cache["at"] = np.asarray(_resolve(place_pos, view), dtype=float) + [0.0, 0.0, p.grasp_dz + p.release_dz]
        return cache["at"] + [0.0, 0.0, p.hover]

    return [
        Move(above, rot, speed=p.speed),
        Move(lambda v: cache["at"], None, speed=p.descend_speed),
        Grip(p.release_width, p.release_time),
        Move(lambda v: cache["at"] + [0.0, 0.0, p.hover], None, speed=p.descend_speed),
    ]


# --- the expert --------------------------------------------------------------------------------------


@dataclass
class _ArmRunner:
    queue: deque[Segment]
    current: Segment | None = None

    def advance(self, ctx: ArmContext) -> None:
        # Several instantaneous segments (Call, arrived Moves) may finish in one tick.
        for _ in range(8):
            if self.current is None:
                if not self.queue:
                    return
                self.current = self.queue.popleft()
                self.current.start(ctx)
            if not self.current.tick(ctx):
                return
            self.current = None

    @property
    def done(self) -> bool:
        return self.current is None and not self.queue


@dataclass
class ScriptedExpert(Expert):
    """Runs one segment queue per arm concurrently; an arm without segments holds its setpoint.

    Setpoints start at each arm's measured pose on the first ``act``; ``home`` (captured then, or given)
    is what :class:`Home` returns to.
    """

    scripts: dict[str, list[Segment]]
    home: dict[str, Setpoint] = field(default_factory=dict)
    _runners: dict[str, _ArmRunner] = field(init=False, default_factory=dict)
    _sp: dict[str, Setpoint] = field(init=False, default_factory=dict)
    # Lift and head are absolute in the action: hold what they were at the start (re-reading the
    # measured value every tick would let a sagging servo drift).
    _lift: float = field(init=False, default=0.0)
    _head: np.ndarray = field(init=False, default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        unknown = set(self.scripts) - set(ARMS)
        if unknown:
            raise SimError(f"scripts for unknown arms {sorted(unknown)}; valid: {list(ARMS)}")
        self._runners = {arm: _ArmRunner(deque(self.scripts.get(arm, []))) for arm in ARMS}

    def _init(self, view: "SimView") -> None:
        for arm in ARMS:
            pos, rot = view.ee_pose_base(arm)
            opening = float(view.gripper_opening(arm))
            self._sp[arm] = Setpoint(np.array(pos, dtype=float), np.array(rot, dtype=float), opening)
            self.home.setdefault(arm, self._sp[arm].copy())
        self._lift = float(view.lift_height())
        self._head = np.asarray(view.head_angles(), dtype=float).copy()

    def act(self, view: "SimView") -> np.ndarray:
        if not self._sp:
            self._init(view)
        for arm in ARMS:
            self._runners[arm].advance(ArmContext(view, arm, self._sp[arm], self.home[arm]))
        cur = {arm: tuple(np.asarray(x, dtype=float) for x in view.ee_pose_base(arm)) for arm in ARMS}
        target = WholeBodyTarget(
            arms={arm: EETarget(sp.pos, sp.rot, sp.gripper) for arm, sp in self._sp.items()},
            base_vel=np.zeros(3),
            lift=self._lift,
            head=self._head,
        )
        return target_to_action(target, cur, view.robot.dof_mask)

    def arm_done(self, arm: str) -> bool:
        return self._runners[arm].done

    @property
    def done(self) -> bool:
        return all(r.done for r in self._runners.values())


def in_turns(steps: Plan) -> dict[str, list[Segment]]:
    """Per-arm scripts that run ``steps`` one after another.

    A step is ``(arm, segments)`` or ``{arm: segments, ...}`` for arms that move together. While one
    step runs, arms outside it hold still, so two arms never reach into the same space unplanned.
    """
    turn = [0]
    pending = [0]

    def my_turn(k: int) -> Callable[["SimView"], bool]:
        return lambda view: turn[0] == k

    def finish(k: int, n_arms: int) -> Callable[["SimView"], None]:
        def fn(view: "SimView") -> None:
            pending[0] += 1
            if pending[0] == n_arms:
                pending[0] = 0
                turn[0] = k + 1

        return fn

    scripts: dict[str, list[Segment]] = {arm: [] for arm in ARMS}
    for k, step in enumerate(steps):
        group = dict(step) if isinstance(step, dict) else {step[0]: step[1]}
        for arm, segments in group.items():
            if arm not in scripts:
                raise SimError(f"unknown arm {arm!r}; valid: {list(ARMS)}")
            scripts[arm].append(Wait(until=my_turn(k), timeout=float("inf")))
            scripts[arm].extend(segments)
            scripts[arm].append(Call(finish(k, len(group))))
    return scripts


# --- task-level helpers ------------------------------------------------------------------------------


class PlannedExpert(Expert):
    """An expert whose steps are planned from the scene on its first tick, then run :func:`in_turns`.

    Planning at the first tick (not from the layout alone) lets the plan use the robot's actual arm
    poses, e.g. to choose the arm nearer each object.
    """

    def __init__(self, plan: Callable[["SimView"], Plan]):
        self._plan = plan
        self._inner: ScriptedExpert | None = None

    def act(self, view: "SimView") -> np.ndarray:
        if self._inner is None:
            self._inner = ScriptedExpert(in_turns(self._plan(view)))
        return self._inner.act(view)

    @property
    def done(self) -> bool:
        return self._inner is not None and self._inner.done


def base_point(view: "SimView", world_pos: Sequence[float]) -> np.ndarray:
    """A world point in the robot-base frame."""
    return np.asarray(view.to_base(np.asarray(world_pos, dtype=float)), dtype=float)


def body_point(body: str, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> Callable[["SimView"], np.ndarray]:
    """Target callable: the body's current position in the base frame, plus a base-frame offset."""
    return lambda view: base_point(view, view.body_pos(body)) + np.asarray(offset, dtype=float)


def body_yaw_base(view: "SimView", body: str) -> float:
    """Yaw of a body's x axis in the robot-base frame."""
    _, rot = view.to_base(view.body_pos(body), view.body_rot(body))
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


# Horizontal distance from an arm's mount within which a straight-down grasp is comfortably inside the
# ViperX workspace at 0-15 cm above the table (measured with the IK: ~0.58 m is the edge).
REACH = 0.55


@dataclass(frozen=True)
class ArmFrame:
    """An arm's geometry for planning, in the robot-base frame, snapshot at the expert's first tick."""

    arm: str
    mount: np.ndarray  # (3,) the arm's base link position
    home_yaw: float  # finger-closing yaw of the rest pose
    home_azimuth: float  # direction from the mount to the rest EE

    def azimuth(self, point_base: Sequence[float]) -> float:
        d = np.asarray(point_base, dtype=float) - self.mount
        return float(np.arctan2(d[1], d[0]))

    def reach(self, point_base: Sequence[float]) -> float:
        return float(np.linalg.norm((np.asarray(point_base, dtype=float) - self.mount)[:2]))

    def yaw_at(self, point_base: Sequence[float]) -> float:
        """The untwisted finger-closing yaw over ``point_base``: the rest yaw turned with the waist."""
        return self.home_yaw + self.azimuth(point_base) - self.home_azimuth


def arm_frames(view: "SimView") -> dict[str, ArmFrame]:
    """Each arm's :class:`ArmFrame`; call while the arms are at rest (the expert's first tick)."""
    frames = {}
    for arm in ARMS:
        pos, rot = view.ee_pose_base(arm)
        mount = base_point(view, view.body_pos(view.robot.arms[arm].root_body))
        d = np.asarray(pos) - mount
        frames[arm] = ArmFrame(arm, mount, float(np.arctan2(rot[1, 1], rot[0, 1])), float(np.arctan2(d[1], d[0])))
    return frames


def best_arm(frames: dict[str, ArmFrame], points_base: Sequence[Sequence[float]]) -> tuple[str, float]:
    """The arm whose farthest reach to ``points_base`` is smallest, and that reach."""
    reach = {arm: max(f.reach(p) for p in points_base) for arm, f in frames.items()}
    arm = min(reach, key=reach.get)
    return arm, reach[arm]


def pick_place_body(
    frame: ArmFrame,
    body: str,
    place_base: Sequence[float],
    p: PickPlaceParams = PickPlaceParams(),
    symmetry: float = np.pi / 2,
) -> list[Segment]:
    """Top-down pick of ``body`` and place at ``place_base`` (base frame; where the body's origin should end).

    The fingers close across the body's faces (``symmetry``: its yaw symmetry, pi/2 for a square block,
    0 for a round one: any yaw) at the face pair nearest the arm's untwisted yaw; the wrist then turns
    with the waist on the way to the place point, so the carried object keeps its heading relative to
    the arm.
    """
    chosen: dict[str, float] = {}
    place_at = np.asarray(place_base, dtype=float)

    def grasp_rot(view: "SimView") -> np.ndarray:
        at = base_point(view, view.body_pos(body))
        ref = frame.yaw_at(at)
        yaw = ref if symmetry <= 0 else grasp_yaw(body_yaw_base(view, body), ref, symmetry)
        chosen["twist"] = yaw - ref
        return top_down_rot(yaw)

    def place_rot(view: "SimView") -> np.ndarray:
        return top_down_rot(frame.yaw_at(place_at) + chosen.get("twist", 0.0))

    return pick(body_point(body), grasp_rot, p) + place(place_at, place_rot, p)


def transfer_plan(
    frames: dict[str, ArmFrame],
    body: str,
    pick_base: Sequence[float],
    place_base: Sequence[float],
    relay_base: Sequence[float],
    p: PickPlaceParams = PickPlaceParams(),
    symmetry: float = np.pi / 2,
) -> Plan:
    """Steps moving ``body`` from ``pick_base`` to ``place_base``: one arm if one reaches both, else a relay.

    A relay puts the object down at ``relay_base`` (a free spot both arms reach, e.g. mid-table) with the
    arm on the pick side, and the other arm takes it on from there, as a person would hand over across
    a wide table without a mid-air pass.
    """
    arm, reach = best_arm(frames, [pick_base, place_base])
    if reach <= REACH:
        return [(arm, pick_place_body(frames[arm], body, place_base, p, symmetry))]
    relay = np.asarray(relay_base, dtype=float)
    first, _ = best_arm(frames, [pick_base, relay])
    second, _ = best_arm({a: f for a, f in frames.items() if a != first}, [relay, place_base])
    # The first arm backs off while the second comes for the object: it has risen clear already.
    return [
        (first, pick_place_body(frames[first], body, relay, p, symmetry)),
        {first: [Ready()], second: pick_place_body(frames[second], body, place_base, p, symmetry)},
    ]


def with_retreats(plan: Plan) -> list[dict[str, list[Segment]]]:
    """``plan`` with each arm sent back to :class:`Ready` as soon as the next step does not use it.

    The retreat runs alongside the next step, so an arm that just placed something mid-table clears
    the way for the other arm (whose IK keeps clear of it) without costing a turn of its own.
    """
    groups = [dict(step) if isinstance(step, dict) else {step[0]: list(step[1])} for step in plan]
    for prev, nxt in zip(groups, groups[1:]):
        for arm in prev:
            if arm not in nxt:
                nxt[arm] = [Ready()]
    return groups


def ready_both() -> dict[str, list[Segment]]:
    """First step of top-down plans: both arms to their :class:`Ready` pose."""
    return {arm: [Ready()] for arm in ARMS}


def home_both() -> dict[str, list[Segment]]:
    """Final step of most plans: both arms back to their rest pose, grippers open."""
    return {arm: [Home()] for arm in ARMS}
