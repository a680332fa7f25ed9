"""MjSpec builders for the props that tabletop tasks place: blocks, fruit, trays, patches, poles, rings, switches.

Every builder adds one body under ``parent`` (usually ``spec.worldbody``) at a world position and
returns it. Body names are the task's handles for predicates (``view.body_pos(name)``); geoms are
named ``{name}/...`` so contacts can be traced back. Movable props get a free joint and explicit
mass; fixtures (trays, patches, poles) are welded to their parent unless ``free=True``.

Contact parameters follow the gym-aloha ViperX cube (condim 4, soft ``solimp``, high sliding
friction) because those are what its finger meshes grasp reliably.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from sim.errors import SimError

Vec = Sequence[float] | np.ndarray

# Named colours (RGBA) shared by tasks so instructions and rendering agree.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.12, 0.12, 1.0),
    "green": (0.15, 0.7, 0.2, 1.0),
    "blue": (0.15, 0.3, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "purple": (0.55, 0.2, 0.75, 1.0),
    "orange": (1.0, 0.55, 0.05, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "grey": (0.5, 0.5, 0.5, 1.0),
    "brown": (0.45, 0.3, 0.15, 1.0),
    "wood": (0.72, 0.55, 0.35, 1.0),
}


@dataclass(frozen=True)
class Contact:
    """Contact parameters of a prop's geoms."""

    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    condim: int = 4
    solref: tuple[float, float] = (0.01, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)


GRIPPABLE = Contact()
# Fixtures only need to stop things; a lower friction lets a dropped prop settle instead of sticking on a rim.
FIXTURE = Contact(friction=(0.6, 0.005, 0.0001), condim=3)


def color(name_or_rgba: str | Vec) -> list[float]:
    if isinstance(name_or_rgba, str):
        try:
            return list(COLORS[name_or_rgba])
        except KeyError:
            raise SimError(f"unknown colour {name_or_rgba!r}; valid: {', '.join(COLORS)}") from None
    rgba = [float(c) for c in name_or_rgba]
    if len(rgba) != 4:
        raise SimError(f"rgba needs 4 components, got {len(rgba)}")
    return rgba


def yaw_quat(yaw: float) -> list[float]:
    """MuJoCo quaternion (w, x, y, z) of a rotation by ``yaw`` about world z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _body(parent: mujoco.MjsBody, name: str, pos: Vec, yaw: float, free: bool, mass: float | None) -> mujoco.MjsBody:
    if not name:
        raise SimError("props need a non-empty body name")
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    if free:
        body.add_freejoint(name=f"{name}/free")
        if mass is None:
            raise SimError(f"free prop {name!r} needs a mass")
    return body


def spec_angle(body: mujoco.MjsBody, radians: float) -> float:
    """``radians`` in the angle unit the spec compiles with: hinge ranges and spring references are
    read in degrees under MuJoCo's default ``<compiler angle="degree">``, which a fresh MjSpec has."""
    return float(np.degrees(radians)) if body.compiler.degree else float(radians)


def _inertial(body: mujoco.MjsBody, mass: float, half_extents: Vec, ipos: Vec = (0.0, 0.0, 0.0)) -> None:
    """Explicit mass and (solid box) inertia of a movable prop.

    Explicit, because scenes built on the ViperX assets compile with ``inertiagrouprange="4 5"``, under
    which geoms in the default group would give a free body no mass at all.
    """
    x, y, z = (2 * float(h) for h in half_extents)
    body.explicitinertial = True
    body.mass = float(mass)
    body.ipos = [float(p) for p in ipos]
    body.inertia = [mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12]


def _geom(
    body: mujoco.MjsBody,
    name: str,
    gtype: mujoco.mjtGeom,
    size: Vec,
    rgba: Vec,
    contact: Contact | None,
    pos: Vec = (0.0, 0.0, 0.0),
    quat: Vec | None = None,
    mass: float | None = None,
    priority: int = 0,
) -> mujoco.MjsGeom:
    """One geom; ``contact=None`` makes it visual only (no collisions).

    ``priority``: MuJoCo mixes a pair's friction by taking the max, so a prop meant to slide on the
    (friction 1) table needs priority over it; the fingers' priority 1 still wins a tie.
    """
    geom = body.add_geom(name=name, type=gtype, size=[float(s) for s in size] + [0.0] * (3 - len(size)), rgba=rgba)
    geom.pos = [float(p) for p in pos]
    if quat is not None:
        geom.quat = [float(q) for q in quat]
    if contact is None:
        geom.contype = 0
        geom.conaffinity = 0
        geom.group = 1
        geom.mass = 0.0
    else:
        geom.friction = list(contact.friction)
        geom.condim = contact.condim
        geom.solref = list(contact.solref)
        geom.solimp = list(contact.solimp)
        geom.priority = priority
    if mass is not None:
        geom.mass = float(mass)
    return geom


def add_box(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    half_size: Vec,
    rgba: str | Vec,
    *,
    yaw: float = 0.0,
    mass: float | None = 0.05,
    free: bool = True,
    contact: Contact = GRIPPABLE,
) -> mujoco.MjsBody:
    """A box (block, package, card); ``pos`` is its centre."""
    body = _body(parent, name, pos, yaw, free, mass)
    _geom(body, f"{name}/box", mujoco.mjtGeom.mjGEOM_BOX, half_size, color(rgba), contact, mass=mass if free else None)
    if free:
        _inertial(body, mass, half_size)
    return body


def add_cylinder(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    radius: float,
    half_height: float,
    rgba: str | Vec,
    *,
    yaw: float = 0.0,
    mass: float | None = 0.05,
    free: bool = True,
    contact: Contact = GRIPPABLE,
) -> mujoco.MjsBody:
    """An upright cylinder (can, cup body, puck); ``pos`` is its centre."""
    body = _body(parent, name, pos, yaw, free, mass)
    _geom(
        body,
        f"{name}/cyl",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [radius, half_height],
        color(rgba),
        contact,
        mass=mass if free else None,
    )
    if free:
        _inertial(body, mass, [radius, radius, half_height])
    return body


def add_sphere(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    radius: float,
    rgba: str | Vec,
    *,
    mass: float | None = 0.05,
    free: bool = True,
    contact: Contact = GRIPPABLE,
) -> mujoco.MjsBody:
    body = _body(parent, name, pos, 0.0, free, mass)
    _geom(
        body,
        f"{name}/sphere",
        mujoco.mjtGeom.mjGEOM_SPHERE,
        [radius],
        color(rgba),
        contact,
        mass=mass if free else None,
    )
    if free:
        _inertial(body, mass, [0.8 * radius] * 3)  # a box of equal inertia is ~0.8 r wide
    return body


def add_capsule(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    radius: float,
    half_length: float,
    rgba: str | Vec,
    *,
    yaw: float = 0.0,
    mass: float | None = 0.05,
    free: bool = True,
    contact: Contact = GRIPPABLE,
) -> mujoco.MjsBody:
    """A capsule lying along its body x axis (so ``yaw`` turns it on the table)."""
    body = _body(parent, name, pos, yaw, free, mass)
    along_x = [float(np.cos(np.pi / 4)), 0.0, float(np.sin(np.pi / 4)), 0.0]  # capsule axis z -> x
    _geom(
        body,
        f"{name}/capsule",
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        [radius, half_length],
        color(rgba),
        contact,
        quat=along_x,
        mass=mass if free else None,
    )
    if free:
        _inertial(body, mass, [half_length + radius, radius, radius])
    return body


def add_tray(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    inner_half: Vec,
    rgba: str | Vec,
    *,
    wall_height: float = 0.025,
    wall: float = 0.006,
    floor: float = 0.004,
    yaw: float = 0.0,
    free: bool = False,
    mass: float | None = None,
) -> mujoco.MjsBody:
    """An open tray/basket: a floor and four walls. ``pos`` is the centre of the floor's underside.

    ``inner_half`` is the (x, y) half extent of the usable floor, which predicates test against.
    """
    if free and mass is None:
        mass = 0.2
    body = _body(parent, name, pos, yaw, free, mass)
    ix, iy = float(inner_half[0]), float(inner_half[1])
    rgba = color(rgba)
    part_mass = None if mass is None else mass / 5
    _geom(
        body,
        f"{name}/floor",
        mujoco.mjtGeom.mjGEOM_BOX,
        [ix + wall, iy + wall, floor / 2],
        rgba,
        FIXTURE,
        pos=[0, 0, floor / 2],
        mass=part_mass,
    )
    hz = wall_height / 2
    z = floor + hz
    walls = {
        "px": ([ix + wall / 2, 0, z], [wall / 2, iy + wall, hz]),
        "nx": ([-ix - wall / 2, 0, z], [wall / 2, iy + wall, hz]),
        "py": ([0, iy + wall / 2, z], [ix, wall / 2, hz]),
        "ny": ([0, -iy - wall / 2, z], [ix, wall / 2, hz]),
    }
    for side, (wpos, wsize) in walls.items():
        _geom(body, f"{name}/wall_{side}", mujoco.mjtGeom.mjGEOM_BOX, wsize, rgba, FIXTURE, pos=wpos, mass=part_mass)
    if free:
        _inertial(body, mass, [ix + wall, iy + wall, (floor + wall_height) / 2], ipos=[0, 0, (floor + wall_height) / 3])
    return body


def add_patch(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    half_size: Vec,
    rgba: str | Vec,
    *,
    yaw: float = 0.0,
    thickness: float = 0.001,
) -> mujoco.MjsBody:
    """A flat coloured marker on a surface (target area). Visual only, so props slide over it freely.

    ``pos`` is a point on the surface; the patch is drawn just above it.
    """
    body = _body(parent, name, [pos[0], pos[1], float(pos[2]) + thickness / 2 + 1e-4], yaw, False, None)
    size = [half_size[0], half_size[1], thickness / 2]
    _geom(body, f"{name}/patch", mujoco.mjtGeom.mjGEOM_BOX, size, color(rgba), None)
    return body


def add_pole(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    radius: float,
    height: float,
    rgba: str | Vec,
    *,
    base_radius: float = 0.04,
    base_height: float = 0.01,
    base_rgba: str | Vec = "wood",
) -> mujoco.MjsBody:
    """A vertical pole on a round base, welded in place. ``pos`` is the centre of the base's underside."""
    body = _body(parent, name, pos, 0.0, False, None)
    _geom(
        body,
        f"{name}/base",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [base_radius, base_height / 2],
        color(base_rgba),
        FIXTURE,
        pos=[0, 0, base_height / 2],
    )
    _geom(
        body,
        f"{name}/rod",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [radius, height / 2],
        color(rgba),
        FIXTURE,
        pos=[0, 0, base_height + height / 2],
    )
    return body


def add_ring(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    major_radius: float,
    minor_radius: float,
    rgba: str | Vec,
    *,
    segments: int = 10,
    height: float | None = None,
    yaw: float = 0.0,
    mass: float = 0.04,
    contact: Contact = GRIPPABLE,
) -> mujoco.MjsBody:
    """A flat ring: ``segments`` straight pieces around the body's z axis, as one rigid body.

    ``height=None`` makes the pieces capsules of radius ``minor_radius`` (a torus); a ``height`` makes
    them upright walls ``2 * minor_radius`` thick and ``height`` tall (a polygonal collar), whose flat
    sides a parallel gripper can pinch. ``major_radius`` reaches the corners of the pieces' centre
    line; ``pos`` is the ring's centre.
    """
    if segments < 3:
        raise SimError(f"a ring needs at least 3 segments, got {segments}")
    if minor_radius >= major_radius:
        raise SimError(f"ring minor radius {minor_radius} must be below its major radius {major_radius}")
    body = _body(parent, name, pos, yaw, True, mass)
    rgba = color(rgba)
    # Each piece spans one chord; walls get a little extra length to close the outer corners.
    half_chord = major_radius * np.sin(np.pi / segments)
    apothem = major_radius * np.cos(np.pi / segments)
    for k in range(segments):
        theta = 2 * np.pi * (k + 0.5) / segments
        centre = apothem * np.array([np.cos(theta), np.sin(theta), 0.0])
        tangent = theta + np.pi / 2
        qz = np.array([np.cos(tangent / 2), 0.0, 0.0, np.sin(tangent / 2)])
        if height is None:
            # Capsule axis (geom z) laid along the tangent: rotate z->x, then yaw to the tangent.
            qy = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, qz, qy)
            _geom(
                body,
                f"{name}/seg{k}",
                mujoco.mjtGeom.mjGEOM_CAPSULE,
                [minor_radius, half_chord],
                rgba,
                contact,
                pos=centre,
                quat=quat,
                mass=mass / segments,
            )
        else:
            half_len = half_chord + minor_radius * np.tan(np.pi / segments)
            _geom(
                body,
                f"{name}/seg{k}",
                mujoco.mjtGeom.mjGEOM_BOX,
                [half_len, minor_radius, height / 2],
                rgba,
                contact,
                pos=centre,
                quat=qz,
                mass=mass / segments,
            )
    # Thin hoop: I_z = m R^2, I_x = I_y = m R^2 / 2.
    body.explicitinertial = True
    body.mass = float(mass)
    body.ipos = [0.0, 0.0, 0.0]
    body.inertia = [mass * apothem**2 / 2, mass * apothem**2 / 2, mass * apothem**2]
    return body


def add_button(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    rgba: str | Vec,
    *,
    cap_radius: float = 0.018,
    cap_height: float = 0.012,
    travel: float = 0.008,
    housing_half: Vec = (0.035, 0.035, 0.01),
    stiffness: float = 60.0,
    yaw: float = 0.0,
) -> mujoco.MjsBody:
    """A push button: a fixed housing and a spring-loaded cap on a vertical slide joint.

    Returns the housing body ``name``; the cap is body ``{name}/cap`` with slide joint ``{name}/press``
    whose displacement (metres, negative = pushed down, limited to ``travel``) tells how far it is pressed.
    ``pos`` is the centre of the housing's underside.
    """
    hx, hy, hz = (float(v) for v in housing_half)
    housing = _body(parent, name, pos, yaw, False, None)
    _geom(housing, f"{name}/housing", mujoco.mjtGeom.mjGEOM_BOX, [hx, hy, hz], color("grey"), FIXTURE, pos=[0, 0, hz])
    cap = housing.add_body(name=f"{name}/cap", pos=[0, 0, 2 * hz + cap_height / 2])
    joint = cap.add_joint(name=f"{name}/press", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    joint.range = [-travel, 0.0]
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.stiffness = [stiffness, 0.0, 0.0]
    joint.springref = 0.0
    joint.damping = [2.0, 0.0, 0.0]
    joint.armature = 0.001
    _geom(
        cap,
        f"{name}/cap",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [cap_radius, cap_height / 2],
        color(rgba),
        FIXTURE,
        mass=0.01,
    )
    _inertial(cap, 0.01, [cap_radius, cap_radius, cap_height / 2])
    return housing


@dataclass(frozen=True)
class RockerSwitch:
    """Dimensions of :func:`add_rocker_switch` (half extents in metres, angles in radians)."""

    plate_half: tuple[float, float, float] = (0.06, 0.045, 0.01)
    paddle_half: tuple[float, float, float] = (0.03, 0.025, 0.006)
    gap: float = 0.008  # paddle underside above the plate when pressed flat
    throw: float = 0.25
    stiffness: float = 0.3  # [N m/rad]

    @property
    def hinge(self) -> np.ndarray:
        """(3,) the hinge axis' point in the plate body's frame."""
        return np.array([self.paddle_half[0], 0.0, 2 * self.plate_half[2] + self.gap + self.paddle_half[2]])

    def press_point(self, along: float = 0.8) -> np.ndarray:
        """(3,) top surface of the raised paddle, ``along`` of the way from hinge to raised end (plate frame)."""
        qx, _, qz = self.paddle_half
        d = along * 2 * qx
        c, s = np.cos(self.throw), np.sin(self.throw)
        return self.hinge + np.array([-d * c - qz * s, 0.0, d * s + qz * c])

    def flat_top(self) -> float:
        """Height of the paddle's top surface above the plate's underside when pressed flat."""
        return float(self.hinge[2] + self.paddle_half[2])


def add_rocker_switch(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    rgba: str | Vec,
    *,
    shape: RockerSwitch = RockerSwitch(),
    yaw: float = 0.0,
) -> mujoco.MjsBody:
    """A light switch lying on the table: a fixed plate and a spring-returned rocker paddle on a hinge.

    At rest (``qpos = 0``) the paddle is tilted up by ``shape.throw``, its raised end towards the body's
    -x; pushing that end down turns hinge ``{name}/toggle`` towards ``-throw`` (flat), against a
    preloaded spring that snaps it back when let go. Returns the plate body; the paddle is
    ``{name}/paddle``. ``pos`` is the centre of the plate's underside.
    """
    px, py, pz = shape.plate_half
    qx, qy, qz = shape.paddle_half
    plate = _body(parent, name, pos, yaw, False, None)
    _geom(plate, f"{name}/plate", mujoco.mjtGeom.mjGEOM_BOX, [px, py, pz], color("white"), FIXTURE, pos=[0, 0, pz])
    # Hinge along body y at the paddle's +x end; a positive turn about y lifts the -x end.
    throw = shape.throw
    tilt = [float(np.cos(throw / 2)), 0.0, float(np.sin(throw / 2)), 0.0]
    paddle = plate.add_body(name=f"{name}/paddle", pos=shape.hinge.tolist(), quat=tilt)
    joint = paddle.add_joint(name=f"{name}/toggle", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
    joint.range = [spec_angle(paddle, -throw), 0.0]
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.stiffness = [shape.stiffness, 0.0, 0.0]
    # Preloaded past the upper stop, so the paddle rests raised and snaps back when let go.
    joint.springref = spec_angle(paddle, 0.5 * throw)
    joint.damping = [0.01, 0.0, 0.0]
    joint.armature = 0.0005
    _geom(
        paddle,
        f"{name}/paddle",
        mujoco.mjtGeom.mjGEOM_BOX,
        [qx, qy, qz],
        color(rgba),
        FIXTURE,
        pos=[-qx, 0, 0],
        mass=0.01,
    )
    _inertial(paddle, 0.01, [qx, qy, qz], ipos=[-qx, 0, 0])
    return plate


@dataclass(frozen=True)
class FruitShape:
    """A fruit-like prop. Round fruit are a sphere with a hidden flat foot so they do not roll away;
    elongated ones are a chain of capsules along the body's y axis (so fingers close along its x)."""

    color: str
    radius: float  # sphere radius, or capsule radius for elongated fruit
    segments: int = 0  # capsules in the arc; 0 = round
    length: float = 0.0  # arc chord of elongated fruit
    bend: float = 0.0  # how far the arc's ends curve up off the middle [m]
    mass: float = 0.05

    @property
    def rest_height(self) -> float:
        """Height of the body origin above the surface it rests on (an arc rests on its middle capsule)."""
        return self.radius - (self.bend / self.segments**2 if self.segments else 0.0)


FRUITS: dict[str, FruitShape] = {
    "apple": FruitShape("red", 0.024, mass=0.06),
    "orange": FruitShape("orange", 0.025, mass=0.06),
    "lime": FruitShape("green", 0.02, mass=0.04),
    "plum": FruitShape("purple", 0.021, mass=0.04),
    "banana": FruitShape("yellow", 0.014, segments=3, length=0.12, bend=0.012, mass=0.05),
}


def add_fruit(
    parent: mujoco.MjsBody, name: str, kind: str, pos: Vec, *, yaw: float = 0.0, contact: Contact = GRIPPABLE
) -> mujoco.MjsBody:
    """A fruit of ``kind`` (see :data:`FRUITS`) resting with its origin at ``pos``."""
    try:
        shape = FRUITS[kind]
    except KeyError:
        raise SimError(f"unknown fruit {kind!r}; valid: {', '.join(FRUITS)}") from None
    body = _body(parent, name, pos, yaw, True, shape.mass)
    rgba = color(shape.color)
    r = shape.radius
    if shape.segments == 0:
        _geom(body, f"{name}/flesh", mujoco.mjtGeom.mjGEOM_SPHERE, [r], rgba, contact, mass=shape.mass * 0.95)
        # A flat foot flush with the sphere's bottom: a round fruit sits still instead of rolling.
        _geom(
            body,
            f"{name}/foot",
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [0.55 * r, 0.002],
            rgba,
            contact,
            pos=[0, 0, -r + 0.002],
            mass=shape.mass * 0.05,
        )
        _geom(
            body,
            f"{name}/stem",
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            [0.002, 0.004],
            color("brown"),
            None,
            pos=[0, 0, r + 0.003],
        )
        _inertial(body, shape.mass, [0.8 * r] * 3)
        return body
    # Elongated: capsules along an arc in the body's y-z plane, the middle one lowest.
    n = shape.segments
    ys = np.linspace(-shape.length / 2, shape.length / 2, n + 1)
    zs = shape.bend * (2 * ys / shape.length) ** 2
    for k in range(n):
        a, b = np.array([0.0, ys[k], zs[k]]), np.array([0.0, ys[k + 1], zs[k + 1]])
        centre, d = (a + b) / 2, b - a
        half = float(np.linalg.norm(d)) / 2
        tilt = float(np.arctan2(d[2], d[1]))  # rotate capsule axis z -> y, then tilt about x
        q_zy = np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
        q_tilt = np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0])
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, q_tilt, q_zy)
        _geom(
            body,
            f"{name}/seg{k}",
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            [r, half],
            rgba,
            contact,
            pos=centre,
            quat=quat,
            mass=shape.mass / n,
        )
    _inertial(body, shape.mass, [r, shape.length / 2 + r, r + shape.bend / 2])
    return body
