"""Pourable fillings (water, beans) as a few dozen small free spheres, and counting them inside a vessel.

A real liquid or a bag of beans is out of reach of a rigid-body sim at the env's control rate, but
a few dozen spheres pour convincingly: they slide to the low side of a tilted container, leave it
through its opening and pile up in whatever is below. Each sphere is its own free body named
``{prefix}{k}``. Sphere geoms take priority over every prop (and over the fingers' priority 1), so
their own contact parameters govern all their contacts: frictionless single-row contacts make
"water" flow and keep the solver cheap; beans get a little friction.

A granule moves on three world-aligned slide joints rather than a free joint: a sphere's spin does
not show, and the arms' IK solves over every DoF of the scene (the rest frozen), so three DoFs per
granule instead of six keep the control tick cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import mujoco
import numpy as np

from sim.errors import SimError
from sim.tasks.objects import Contact, Vec, _geom, _inertial, color

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

PRIORITY = 2  # above the fingers' 1: a granule's contacts use its own parameters


@dataclass(frozen=True)
class Granules:
    """``count`` spheres of ``radius`` (m) and ``mass`` (kg) each."""

    count: int
    radius: float
    mass: float
    rgba: tuple[float, float, float, float]
    contact: Contact

    def __post_init__(self) -> None:
        if self.count < 1 or self.radius <= 0 or self.mass <= 0:
            raise SimError(f"granules need count >= 1, radius > 0 and mass > 0, got {self}")


# condim 1: no friction at all, the cheapest contact; a soft-ish solref keeps a pile from jittering.
WATER = Granules(
    30,
    0.006,
    0.001,
    (0.25, 0.55, 0.95, 1.0),
    Contact(friction=(0.0, 0.0, 0.0), condim=1, solref=(0.01, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0)),
)
BEANS = Granules(
    30,
    0.0065,
    0.002,
    (0.55, 0.32, 0.14, 1.0),
    Contact(friction=(0.3, 0.005, 0.0001), condim=3, solref=(0.01, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0)),
)


def granule_names(prefix: str, count: int) -> list[str]:
    return [f"{prefix}{k}" for k in range(count)]


def fill_points(count: int, radius: float, half_x: float, half_y: float, gap: float = 0.001) -> np.ndarray:
    """(count, 3) sphere centres stacked layer by layer in an ``2 half_x`` x ``2 half_y`` box, from z = radius.

    A square grid of pitch ``2 radius + gap`` starts every sphere apart, so nothing overlaps at the
    first step; the pile settles under gravity in the first few ticks.
    """
    pitch = 2 * radius + gap
    nx = int(np.floor((2 * half_x - 2 * radius) / pitch)) + 1
    ny = int(np.floor((2 * half_y - 2 * radius) / pitch)) + 1
    if nx < 1 or ny < 1 or 2 * radius > 2 * min(half_x, half_y):
        raise SimError(f"no room for spheres of radius {radius} in a {2 * half_x} x {2 * half_y} m container")
    xs = (np.arange(nx) - (nx - 1) / 2) * pitch
    ys = (np.arange(ny) - (ny - 1) / 2) * pitch
    layer = np.array([(x, y) for x in xs for y in ys])  # (nx * ny, 2)
    pts = [np.r_[layer[k % len(layer)], radius + (k // len(layer)) * pitch] for k in range(count)]
    return np.array(pts)


def add_granules(
    parent: mujoco.MjsBody, prefix: str, origin: Vec, rot: np.ndarray, points: np.ndarray, g: Granules
) -> list[str]:
    """One free sphere per row of ``points`` (container frame), placed at ``origin + rot @ point`` (world)."""
    names = granule_names(prefix, len(points))
    origin = np.asarray(origin, dtype=float)
    for name, p in zip(names, np.asarray(points, dtype=float), strict=True):
        body = parent.add_body(name=name, pos=(origin + rot @ p).tolist())
        for axis, label in zip(np.eye(3), "xyz", strict=True):
            body.add_joint(name=f"{name}/{label}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist())
        _geom(
            body,
            f"{name}/sphere",
            mujoco.mjtGeom.mjGEOM_SPHERE,
            [g.radius],
            color(g.rgba),
            g.contact,
            mass=g.mass,
            priority=PRIORITY,
        )
        _inertial(body, g.mass, [0.8 * g.radius] * 3)
    return names


def positions(view: "SimView", names: Sequence[str]) -> np.ndarray:
    """(n, 3) world centres of the named granules."""
    ids = [view.body_id(n) for n in names]
    return view.data.xpos[ids].copy()


def count_in_cylinder(view: "SimView", names: Sequence[str], body: str, radius: float, z_lo: float, z_hi: float) -> int:
    """How many granules lie within ``radius`` of ``body``'s z axis, between ``z_lo`` and ``z_hi`` along it."""
    rel = positions(view, names) - view.body_pos(body)  # (n, 3)
    local = rel @ view.body_rot(body)  # (n, 3) in the body frame
    inside = (np.hypot(local[:, 0], local[:, 1]) < radius) & (local[:, 2] > z_lo) & (local[:, 2] < z_hi)
    return int(np.count_nonzero(inside))


def count_in_box(
    view: "SimView", names: Sequence[str], body: str, half: Sequence[float], z_lo: float, z_hi: float
) -> int:
    """How many granules lie inside ``body``'s box ``|x| < half[0], |y| < half[1], z_lo < z < z_hi`` (body frame)."""
    local = (positions(view, names) - view.body_pos(body)) @ view.body_rot(body)  # (n, 3)
    inside = (
        (np.abs(local[:, 0]) < half[0]) & (np.abs(local[:, 1]) < half[1]) & (local[:, 2] > z_lo) & (local[:, 2] < z_hi)
    )
    return int(np.count_nonzero(inside))
