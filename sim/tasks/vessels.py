"""MjSpec builders for round kitchenware: hollow vessels (cup, bowl, pot), lids with a knob, plates, spoons.

A hollow vessel is a floor disc plus ``segments`` flat wall boxes around its axis, all in one rigid
body, so grippers can pinch a rim and things can fall inside. A polygonal wall also keeps a cup
lying on its side from rolling away. Conventions follow :mod:`sim.tasks.objects`: the body is the
predicate handle, geoms are named ``{name}/...``, movable props get a free joint and explicit mass.
Unlike :mod:`sim.tasks.objects` these take a full orientation quaternion, because a cup may start
lying on its side.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim.tasks.base import SimError
from sim.tasks.objects import FIXTURE, GRIPPABLE, Contact, Vec, _geom, color


@dataclass(frozen=True)
class VesselShape:
    """Dimensions of a hollow round vessel; the body frame sits at the centre of the floor's underside."""

    radius: float  # outer radius (m)
    height: float  # floor underside to rim (m)
    wall: float = 0.005
    floor: float = 0.006
    segments: int = 12

    def __post_init__(self) -> None:
        if self.segments < 6:
            raise SimError(f"a vessel needs at least 6 wall segments, got {self.segments}")
        if not 0 < self.wall < self.radius:
            raise SimError(f"vessel wall {self.wall} must be in (0, radius={self.radius})")
        if not 0 < self.floor < self.height:
            raise SimError(f"vessel floor {self.floor} must be in (0, height={self.height})")

    @property
    def inner_radius(self) -> float:
        return self.radius - self.wall


def _free_body(
    parent: mujoco.MjsBody, name: str, pos: Vec, quat: Vec, free: bool, mass: float | None
) -> mujoco.MjsBody:
    if not name:
        raise SimError("props need a non-empty body name")
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=[float(q) for q in quat])
    if free:
        if mass is None or mass <= 0:
            raise SimError(f"free prop {name!r} needs a positive mass, got {mass}")
        body.add_freejoint(name=f"{name}/free")
    return body


def add_vessel(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    shape: VesselShape,
    rgba: str | Vec,
    *,
    quat: Vec = (1.0, 0.0, 0.0, 0.0),
    mass: float | None = 0.05,
    free: bool = True,
    contact: Contact = GRIPPABLE,
    inner_rgba: str | Vec | None = None,
    priority: int = 0,
) -> mujoco.MjsBody:
    """A cup, bowl or pot: floor + polygonal wall. ``pos`` is the centre of the floor's underside.

    The vessel's axis (floor to rim) is the body's z axis; ``quat`` orients it (lying cups).
    ``priority=1`` makes ``contact``'s friction govern its contacts with the table (see :func:`sim.tasks.objects._geom`).
    """
    body = _free_body(parent, name, pos, quat, free, mass)
    rgba_l = color(rgba)
    n = shape.segments
    part = None if mass is None or not free else mass / (n + 1)
    _geom(
        body,
        f"{name}/floor",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [shape.radius * 0.97, shape.floor / 2],
        color(inner_rgba) if inner_rgba is not None else rgba_l,
        contact,
        pos=[0, 0, shape.floor / 2],
        mass=part,
        priority=priority,
    )
    r_mid = shape.radius - shape.wall / 2
    # Chord half length at the mid radius, slightly enlarged so neighbouring boxes overlap (no gaps).
    half_chord = r_mid * np.tan(np.pi / n) * 1.02
    hz = (shape.height - shape.floor) / 2
    for k in range(n):
        theta = 2 * np.pi * k / n
        _geom(
            body,
            f"{name}/wall{k}",
            mujoco.mjtGeom.mjGEOM_BOX,
            [shape.wall / 2, half_chord, hz],
            rgba_l,
            contact,
            pos=[r_mid * np.cos(theta), r_mid * np.sin(theta), shape.floor + hz],
            quat=[np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)],
            mass=part,
            priority=priority,
        )
    return body


def add_plate(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    radius: float,
    rgba: str | Vec,
    *,
    thickness: float = 0.012,
    rim: float = 0.006,
    mass: float = 0.15,
    friction: float = 0.35,
) -> mujoco.MjsBody:
    """A flat plate with a raised rim ring; ``pos`` is the centre of its underside.

    Low sliding friction against the table lets a gripper push it without it tipping.
    """
    if radius <= rim:
        raise SimError(f"plate radius {radius} must exceed its rim {rim}")
    body = _free_body(parent, name, pos, (1, 0, 0, 0), True, mass)
    slide = Contact(friction=(friction, 0.005, 0.0001), condim=3)
    rgba_l = color(rgba)
    _geom(
        body,
        f"{name}/disc",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [radius, thickness / 2],
        rgba_l,
        slide,
        pos=[0, 0, thickness / 2],
        mass=mass * 0.7,
        priority=1,
    )
    n = 16
    half_chord = (radius - rim / 2) * np.tan(np.pi / n) * 1.02
    for k in range(n):
        theta = 2 * np.pi * k / n
        r = radius - rim / 2
        _geom(
            body,
            f"{name}/rim{k}",
            mujoco.mjtGeom.mjGEOM_BOX,
            [rim / 2, half_chord, rim / 2],
            rgba_l,
            slide,
            pos=[r * np.cos(theta), r * np.sin(theta), thickness + rim / 2],
            quat=[np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)],
            mass=mass * 0.3 / n,
            priority=1,
        )
    return body


def add_lid(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    radius: float,
    lip_radius: float,
    rgba: str | Vec,
    *,
    thickness: float = 0.008,
    knob_radius: float = 0.013,
    knob_height: float = 0.03,
    lip_depth: float = 0.01,
    mass: float = 0.12,
) -> mujoco.MjsBody:
    """A pot lid: a disc, a knob on top to grasp, and a lip below that drops inside the pot's rim.

    The lip centres the lid on the pot (as real lids do). ``pos`` is the centre of the disc's
    underside; the knob top is at ``thickness + knob_height``. Site ``{name}/knob`` marks the grasp point.
    """
    if lip_radius >= radius:
        raise SimError(f"lid lip radius {lip_radius} must be below the lid radius {radius}")
    body = _free_body(parent, name, pos, (1, 0, 0, 0), True, mass)
    rgba_l = color(rgba)
    _geom(
        body,
        f"{name}/disc",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [radius, thickness / 2],
        rgba_l,
        FIXTURE,
        pos=[0, 0, thickness / 2],
        mass=mass * 0.6,
    )
    _geom(
        body,
        f"{name}/lip",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [lip_radius, lip_depth / 2],
        rgba_l,
        FIXTURE,
        pos=[0, 0, -lip_depth / 2],
        mass=mass * 0.2,
    )
    _geom(
        body,
        f"{name}/knob",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [knob_radius, knob_height / 2],
        color("black"),
        GRIPPABLE,
        pos=[0, 0, thickness + knob_height / 2],
        mass=mass * 0.2,
    )
    body.add_site(name=f"{name}/knob", pos=[0, 0, thickness + knob_height / 2], size=[0.005, 0, 0])
    return body


def add_spoon(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    rgba: str | Vec,
    *,
    yaw: float = 0.0,
    handle_half: Vec = (0.065, 0.009, 0.008),
    head_half: Vec = (0.03, 0.022, 0.008),
    mass: float = 0.04,
) -> mujoco.MjsBody:
    """A wooden spoon lying flat: a box handle along body -x and an ellipsoid head along +x.

    ``pos`` is the handle's centre at table contact height (its underside); site ``{name}/head``
    marks the head's centre, which predicates test against a bowl. The handle is thick enough
    for fingertips to straddle it above the table.
    """
    hx, hy, hz = (float(v) for v in handle_half)
    ex, ey, ez = (float(v) for v in head_half)
    body = _free_body(parent, name, pos, (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)), True, mass)
    rgba_l = color(rgba)
    _geom(
        body,
        f"{name}/handle",
        mujoco.mjtGeom.mjGEOM_BOX,
        [hx, hy, hz],
        rgba_l,
        GRIPPABLE,
        pos=[0, 0, hz],
        mass=mass * 0.6,
    )
    _geom(
        body,
        f"{name}/head",
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        [ex, ey, ez],
        rgba_l,
        GRIPPABLE,
        pos=[hx + ex * 0.8, 0, ez],
        mass=mass * 0.4,
    )
    body.add_site(name=f"{name}/head", pos=[hx + ex * 0.8, 0, ez], size=[0.005, 0, 0])
    return body
