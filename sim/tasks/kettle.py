"""A lidded kettle with a side handle and a spout, as one rigid body, and where a hand takes it.

The body is a round pot of wall boxes (as :mod:`sim.tasks.vessels`) closed by a lid; the two wall
boxes under the spout stop short of the lid, leaving the hole the water leaves by, and a channel
outside (a floor and two cheeks, rising at ``spout_rise``) carries it to the tip. The handle is a
vertical bar on two struts at the body's -x; the spout points along +y, a quarter turn from it.
Site ``{name}/spout`` marks the tip, ``{name}/handle`` the middle of the bar.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim.errors import SimError
from sim.tasks.objects import GRIPPABLE, Vec, _geom, _inertial, color, yaw_quat
from sim.tasks.primitives import base_point
from sim.tasks.tilt import side_grasp_rot

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView


@dataclass(frozen=True)
class KettleShape:
    radius: float = 0.045
    height: float = 0.11  # floor underside to the lid's underside
    wall: float = 0.005
    floor: float = 0.006
    segments: int = 16
    hole: float = 0.03  # height of the spout hole under the lid
    spout_length: float = 0.05
    spout_width: float = 0.03  # inside the channel
    spout_rise: float = np.deg2rad(30.0)
    handle_gap: float = 0.006  # between the wall and the bar (the fingertips stop short of the bar's inner face)
    # The bar (radial, across) is thick: the finger servos squeeze harder the wider they are held open,
    # and a wide contact patch keeps the kettle from turning about the pads under its own weight.
    handle_half: tuple[float, float] = (0.015, 0.022)
    handle_low: float = 0.015  # bar from here ...
    handle_high: float = 0.105  # ... to here above the floor's underside
    mass: float = 0.08

    def __post_init__(self) -> None:
        if not 0 < self.hole < self.height - self.floor:
            raise SimError(f"kettle hole {self.hole} must fit in its wall ({self.height - self.floor})")
        if self.spout_width >= 2 * self.radius * np.sin(2 * np.pi / self.segments):
            raise SimError(f"kettle spout width {self.spout_width} is wider than its two-segment hole")

    @property
    def inner_radius(self) -> float:
        return self.radius - self.wall

    @property
    def handle_x(self) -> float:
        """The bar's centre line in the body frame (it is at -x)."""
        return -(self.radius + self.handle_gap + self.handle_half[0])

    @property
    def grasp_z(self) -> float:
        return (self.handle_low + self.handle_high) / 2

    @property
    def tip(self) -> np.ndarray:
        """(3,) the spout tip (channel floor's outer end, middle), body frame."""
        r_mid = self.radius - self.wall / 2
        z0 = self.height - self.hole
        e = self.spout_rise
        return np.array([0.0, r_mid + self.spout_length * np.cos(e), z0 + self.spout_length * np.sin(e)])


KETTLE = KettleShape()


def _walls(body: mujoco.MjsBody, name: str, s: KettleShape, rgba: list[float], part: float) -> None:
    n = s.segments
    r_mid = s.radius - s.wall / 2
    half_chord = r_mid * np.tan(np.pi / n) * 1.02
    for k in range(n):
        theta = 2 * np.pi * (k + 0.5) / n  # segment edges meet at +y: the hole is centred on the spout
        under_spout = abs(np.angle(np.exp(1j * (theta - np.pi / 2)))) < 2 * np.pi / n
        top = s.height - (s.hole if under_spout else 0.0)
        hz = (top - s.floor) / 2
        _geom(
            body,
            f"{name}/wall{k}",
            mujoco.mjtGeom.mjGEOM_BOX,
            [s.wall / 2, half_chord, hz],
            rgba,
            GRIPPABLE,
            pos=[r_mid * np.cos(theta), r_mid * np.sin(theta), s.floor + hz],
            quat=[np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)],
            mass=part,
        )


def _spout(body: mujoco.MjsBody, name: str, s: KettleShape, rgba: list[float], part: float) -> None:
    e, t = s.spout_rise, 0.003
    along = np.array([0.0, np.cos(e), np.sin(e)])  # up the channel
    normal = np.array([0.0, -np.sin(e), np.cos(e)])  # out of the channel floor
    start = np.array([0.0, s.radius - s.wall, s.height - s.hole])
    quat = [np.cos(e / 2), np.sin(e / 2), 0.0, 0.0]  # turn about x by the rise
    mid = start + along * s.spout_length / 2
    _geom(
        body,
        f"{name}/spout_floor",
        mujoco.mjtGeom.mjGEOM_BOX,
        [s.spout_width / 2 + t, s.spout_length / 2, t / 2],
        rgba,
        GRIPPABLE,
        pos=mid - normal * t / 2,
        quat=quat,
        mass=part,
    )
    cheek = 0.014  # half height of the channel's sides
    for sign in (1, -1):
        _geom(
            body,
            f"{name}/spout_side{'ab'[sign < 0]}",
            mujoco.mjtGeom.mjGEOM_BOX,
            [t / 2, s.spout_length / 2, cheek],
            rgba,
            GRIPPABLE,
            pos=mid + normal * cheek + [sign * (s.spout_width / 2 + t / 2), 0.0, 0.0],
            quat=quat,
            mass=part,
        )


def _handle(body: mujoco.MjsBody, name: str, s: KettleShape, part: float) -> None:
    black = color("black")
    hz = (s.handle_high - s.handle_low) / 2
    _geom(
        body,
        f"{name}/handle",
        mujoco.mjtGeom.mjGEOM_BOX,
        [*s.handle_half, hz],
        black,
        GRIPPABLE,
        pos=[s.handle_x, 0.0, s.grasp_z],
        mass=part,
    )
    strut_half = (s.handle_gap + 0.004) / 2
    for label, zc in (("low", s.handle_low + 0.005), ("high", s.handle_high - 0.005)):
        _geom(
            body,
            f"{name}/strut_{label}",
            mujoco.mjtGeom.mjGEOM_BOX,
            [strut_half, 0.006, 0.005],
            black,
            GRIPPABLE,
            pos=[-(s.radius + strut_half - 0.002), 0.0, zc],
            mass=part,
        )
    body.add_site(name=f"{name}/handle", pos=[s.handle_x, 0.0, s.grasp_z], size=[0.005, 0, 0])


def add_kettle(
    parent: mujoco.MjsBody, name: str, pos: Vec, yaw: float, s: KettleShape = KETTLE, rgba: str | Vec = "red"
) -> mujoco.MjsBody:
    """A free kettle standing at ``pos`` (centre of the floor's underside), its handle (body -x) turned by ``yaw``."""
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    body.add_freejoint(name=f"{name}/free")
    rgba_l = color(rgba)
    parts = s.segments + 7
    part = s.mass / parts
    _geom(
        body,
        f"{name}/floor",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [s.radius * 0.97, s.floor / 2],
        rgba_l,
        GRIPPABLE,
        pos=[0, 0, s.floor / 2],
        mass=part,
    )
    _walls(body, name, s, rgba_l, part)
    _geom(
        body,
        f"{name}/lid",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [s.radius, 0.003],
        rgba_l,
        GRIPPABLE,
        pos=[0, 0, s.height + 0.003],
        mass=part,
    )
    _geom(
        body, f"{name}/knob", mujoco.mjtGeom.mjGEOM_SPHERE, [0.008], color("black"), None, pos=[0, 0, s.height + 0.01]
    )
    _spout(body, name, s, rgba_l, part)
    _handle(body, name, s, part)
    body.add_site(name=f"{name}/spout", pos=s.tip.tolist(), size=[0.004, 0, 0])
    _inertial(body, s.mass, [s.radius, s.radius, s.height / 2], ipos=[0.0, 0.0, s.height / 2])
    return body


def spout_world(view: "SimView", name: str) -> np.ndarray:
    return view.data.site(f"{name}/spout").xpos.copy()


def handle_grasp(view: "SimView", name: str, arm: str) -> tuple[np.ndarray, np.ndarray]:
    """(EE point (3,), EE rotation (3, 3)), base frame, with which ``arm`` pinches the handle bar from outside.

    The gripper is horizontal, its approach axis pointing from the bar at the kettle's axis and the
    fingers closing across the bar (see :func:`~sim.tasks.tilt.side_grasp_rot`).
    """
    bar = base_point(view, view.data.site(f"{name}/handle").xpos)
    axis = base_point(view, view.body_pos(name))
    return bar, side_grasp_rot(axis - bar, view.ee_pose_base(arm)[1])
