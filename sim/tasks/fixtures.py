"""MjSpec builders for articulated and cavity fixtures: a cabinet of sliding drawers, a wall outlet with slots.

Both are welded to their parent (so the IK keeps the arms clear of their frames, see
:func:`sim.ik_limits.fixture_geoms`); a cabinet's drawers ride on slide joints and so are not
fixtures: grippers may take their handles. Conventions follow :mod:`sim.tasks.objects`: the body is
the predicate handle, geoms are named ``{name}/...``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim.errors import SimError
from sim.tasks.objects import FIXTURE, Contact, Vec, _geom, _inertial, color, yaw_quat

BOX = mujoco.mjtGeom.mjGEOM_BOX


def _span_box(
    body: mujoco.MjsBody,
    name: str,
    lo: Vec,
    hi: Vec,
    rgba,
    contact: Contact | None = FIXTURE,
    mass: float | None = None,
) -> None:
    """A box geom filling the axis-aligned span ``lo``..``hi`` of ``body``'s frame."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if np.any(hi_a <= lo_a):
        raise SimError(f"box {name!r} has an empty span {lo_a.tolist()}..{hi_a.tolist()}")
    _geom(body, name, BOX, (hi_a - lo_a) / 2, rgba, contact, pos=(hi_a + lo_a) / 2, mass=mass)


# --- wall outlet -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OutletShape:
    """A block standing on the table whose front face holds a recess with two blade slots at its floor.

    Body frame: the face is the plane x = 0 with the block behind it (x > 0), so the socket axis
    (the way a plug goes in) is body +x; z = 0 is the block's underside. The plug's body enters the
    recess (which keeps an inserted plug from drooping), its blades the slots behind it.
    """

    half: tuple[float, float, float] = (0.02, 0.045, 0.035)  # block half extents (x depth, y width, z height)
    socket_height: float = 0.04  # recess and slot centres above the underside
    recess_half: tuple[float, float] = (0.019, 0.015)  # (y, z) half extents of the recess' opening
    recess_depth: float = 0.008
    slot_spacing: float = 0.0127  # between the two slot centres (y)
    slot_half: tuple[float, float] = (0.0023, 0.0042)  # (y, z) half extents of each slot's opening
    slot_depth: float = 0.022

    def __post_init__(self) -> None:
        hx, hy, hz = self.half
        ry, rz = self.recess_half
        sy, sz = self.slot_half
        if not 0 < self.recess_depth + self.slot_depth < 2 * hx:
            raise SimError(
                f"outlet recess {self.recess_depth} + slot depth {self.slot_depth} must fit in the block's "
                f"depth {2 * hx}"
            )
        if not (rz < self.socket_height < 2 * hz - rz) or ry >= hy:
            raise SimError(
                f"outlet recess {self.recess_half} at height {self.socket_height} does not fit in the block {self.half}"
            )
        if not (sy < self.slot_spacing / 2 < ry - sy) or sz >= rz:
            raise SimError(
                f"outlet slots {self.slot_half} {self.slot_spacing} apart do not fit in the recess {self.recess_half}"
            )

    def slot_centres(self) -> np.ndarray:
        """(2, 3) the slots' entry centres on the recess floor, body frame."""
        s = self.slot_spacing / 2
        x = self.recess_depth
        return np.array([[x, -s, self.socket_height], [x, s, self.socket_height]])


def _holed_layer(
    body: mujoco.MjsBody,
    name: str,
    x0: float,
    x1: float,
    half: Vec,
    zc: float,
    holes_y: list[tuple[float, float]],
    hole_z: float,
    rgba,
) -> None:
    """Boxes filling the slab ``x0..x1`` of a block (``half`` its half extents) except rectangular holes.

    The holes share the z band ``zc +- hole_z`` and span ``holes_y`` (sorted (y0, y1) pairs) across it.
    """
    _, hy, hz = half
    _span_box(body, f"{name}_below", [x0, -hy, 0.0], [x1, hy, zc - hole_z], rgba)
    _span_box(body, f"{name}_above", [x0, -hy, zc + hole_z], [x1, hy, 2 * hz], rgba)
    edges = [-hy] + [y for pair in holes_y for y in pair] + [hy]
    for k in range(0, len(edges), 2):
        _span_box(body, f"{name}_band{k // 2}", [x0, edges[k], zc - hole_z], [x1, edges[k + 1], zc + hole_z], rgba)


def add_outlet(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    shape: OutletShape = OutletShape(),
    *,
    yaw: float = 0.0,
    rgba: str | Vec = "white",
) -> mujoco.MjsBody:
    """A wall outlet welded in place: boxes around a recess and two open slots (real cavities).

    ``pos`` is the bottom of the face's centre line; ``yaw`` turns the socket axis (body +x). Site
    ``{name}/socket`` marks the point midway between the slot entries, oriented as the body.
    """
    hx, hy, hz = shape.half
    ry, rz = shape.recess_half
    sy, sz = shape.slot_half
    s, zs = shape.slot_spacing / 2, shape.socket_height
    r, depth = shape.recess_depth, shape.recess_depth + shape.slot_depth
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    rgba_l = color(rgba)
    _holed_layer(body, f"{name}/face", 0.0, r, shape.half, zs, [(-ry, ry)], rz, rgba_l)
    _holed_layer(body, f"{name}/slots", r, depth, shape.half, zs, [(-s - sy, -s + sy), (s - sy, s + sy)], sz, rgba_l)
    _span_box(body, f"{name}/back", [depth, -hy, 0.0], [2 * hx, hy, 2 * hz], rgba_l)
    # Dark slot bottoms, visual only, so the openings read as holes in a camera image.
    for k, y in enumerate((-s, s)):
        _span_box(
            body, f"{name}/hole{k}", [depth - 0.001, y - sy, zs - sz], [depth, y + sy, zs + sz], color("black"), None
        )
    body.add_site(name=f"{name}/socket", pos=[r, 0.0, zs], size=[0.003, 0, 0])
    return body


# --- drawer cabinet ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CabinetShape:
    """A cabinet of ``levels`` drawers stacked one above another, each on a slide joint.

    Body frame: origin at the middle of the front opening's bottom edge, the cabinet behind it
    (x > 0), so drawers open along body -x. Level 0 is the bottom drawer.
    """

    depth: float = 0.18  # x, front to back
    width: float = 0.26  # y
    levels: int = 3
    slot_height: float = 0.06  # clear height of each drawer's bay
    plate: float = 0.008  # thickness of the carcass' plates and walls
    travel: float = 0.14  # how far a drawer slides out
    drawer_height: float = 0.035  # floor underside to the top of a drawer's walls
    drawer_wall: float = 0.005
    front_thickness: float = 0.012
    handle_length: float = 0.045  # the upright bar
    handle_radius: float = 0.005
    handle_standoff: float = 0.03  # from the front's face to the handle bar's axis
    handle_offsets: tuple[float, ...] = (-0.04, 0.0, 0.04)  # y of each level's handle, bottom first
    damping: float = 6.0  # [N s/m]
    frictionloss: float = 0.4  # [N]: a drawer stays where it was left

    def __post_init__(self) -> None:
        if self.levels < 1 or len(self.handle_offsets) != self.levels:
            raise SimError(
                f"cabinet needs one handle offset per level: {self.levels} levels, {len(self.handle_offsets)} offsets"
            )
        if self.drawer_height >= self.slot_height:
            raise SimError(f"drawer height {self.drawer_height} must be below the bay height {self.slot_height}")
        if self.travel >= self.depth:
            raise SimError(f"drawer travel {self.travel} must be below the cabinet depth {self.depth}")

    @property
    def height(self) -> float:
        return self.plate + self.levels * (self.slot_height + self.plate)

    def bay_bottom(self, level: int) -> float:
        """Height of level ``level``'s bay floor above the cabinet's underside."""
        if not 0 <= level < self.levels:
            raise SimError(f"cabinet level {level} out of range; valid: 0..{self.levels - 1}")
        return self.plate + level * (self.slot_height + self.plate)

    @property
    def drawer_depth(self) -> float:
        return self.depth - self.plate - 0.006  # a gap to the back wall

    @property
    def drawer_half_width(self) -> float:
        return self.width / 2 - self.plate - 0.003

    @property
    def inner_half(self) -> tuple[float, float]:
        """(x, y) half extents of a drawer's usable floor."""
        return ((self.drawer_depth - self.drawer_wall) / 2, self.drawer_half_width - self.drawer_wall)

    @property
    def floor_thickness(self) -> float:
        return self.drawer_wall


def drawer_name(cabinet: str, level: int) -> str:
    return f"{cabinet}/drawer{level}"


def drawer_joint(cabinet: str, level: int) -> str:
    return f"{cabinet}/drawer{level}/slide"


def add_cabinet(
    spec: mujoco.MjSpec,
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec,
    shape: CabinetShape = CabinetShape(),
    *,
    yaw: float = 0.0,
    rgba: str | Vec = "wood",
    drawer_rgba: str | Vec = (0.85, 0.8, 0.7, 1.0),
) -> mujoco.MjsBody:
    """A cabinet welded in place, with drawers ``{name}/drawer{k}`` on slide joints ``{name}/drawer{k}/slide``.

    ``pos`` is the middle of the front opening's bottom edge. A slide reads 0 when the drawer is
    shut and ``shape.travel`` when fully out. Each drawer has sites ``.../handle`` (the bar's
    middle) and ``.../inside`` (its floor's top centre).
    """
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    d, hw, t, top = shape.depth, shape.width / 2, shape.plate, shape.height
    rgba_l = color(rgba)
    _span_box(body, f"{name}/back", [d - t, -hw, 0.0], [d, hw, top], rgba_l)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        y0, y1 = sorted((sign * hw, sign * (hw - t)))
        _span_box(body, f"{name}/side_{side}", [0.0, y0, 0.0], [d - t, y1, top], rgba_l)
    for k in range(shape.levels + 1):
        z = k * (shape.slot_height + t)
        _span_box(body, f"{name}/plate{k}", [0.0, -hw + t, z], [d - t, hw - t, z + t], rgba_l)
    for level in range(shape.levels):
        _add_drawer(body, drawer_name(name, level), level, shape, color(drawer_rgba))
        # A drawer's parent is welded to the world, where MuJoCo's parent-child filter does not
        # apply; the slide's limits bound it instead of the carcass.
        spec.add_exclude(bodyname1=name, bodyname2=drawer_name(name, level))
    return body


def _add_drawer(cabinet: mujoco.MjsBody, name: str, level: int, shape: CabinetShape, rgba: list[float]) -> None:
    floor_z = shape.bay_bottom(level) + 0.002
    drawer = cabinet.add_body(name=name, pos=[0.0, 0.0, floor_z])
    joint = drawer.add_joint(name=f"{name}/slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1.0, 0.0, 0.0])
    joint.range = [0.0, shape.travel]
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.damping = [shape.damping, 0.0, 0.0]
    joint.frictionloss = shape.frictionloss
    joint.armature = 0.05
    dx, dy, w, h = shape.drawer_depth, shape.drawer_half_width, shape.drawer_wall, shape.drawer_height
    _span_box(drawer, f"{name}/floor", [0.0, -dy, 0.0], [dx, dy, w], rgba)
    _span_box(drawer, f"{name}/back", [dx - w, -dy, w], [dx, dy, h], rgba)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        y0, y1 = sorted((sign * dy, sign * (dy - w)))
        _span_box(drawer, f"{name}/side_{side}", [0.0, y0, w], [dx - w, y1, h], rgba)
    # The front covers the bay's opening, proud of the carcass.
    ft, fy = shape.front_thickness, shape.width / 2 - 0.002
    _span_box(drawer, f"{name}/front", [-ft, -fy, -0.001], [0.0, fy, shape.slot_height + shape.plate - 0.004], rgba)
    # An upright bar on two standoffs: fingers closing sideways pinch it without reaching behind it.
    hy = shape.handle_offsets[level]
    hz = (shape.slot_height + shape.plate) / 2
    bar_x = -ft - shape.handle_standoff
    r, half = shape.handle_radius, shape.handle_length / 2
    _geom(
        drawer, f"{name}/handle", mujoco.mjtGeom.mjGEOM_CYLINDER, [r, half], color("grey"), FIXTURE, pos=[bar_x, hy, hz]
    )
    for k, sign in enumerate((1.0, -1.0)):
        zc = hz + sign * (half - 0.004)
        _span_box(
            drawer, f"{name}/post{k}", [bar_x, hy - 0.004, zc - 0.004], [-ft, hy + 0.004, zc + 0.004], color("grey")
        )
    drawer.add_site(name=f"{name}/handle", pos=[bar_x, hy, hz], size=[0.004, 0, 0])
    drawer.add_site(name=f"{name}/inside", pos=[(dx - w) / 2, 0.0, w], size=[0.004, 0, 0])
    _inertial(drawer, 0.3, [dx / 2, dy, h / 2], ipos=[dx / 2, 0.0, h / 2])
