"""Baskets and what the basket tasks share: the builder, the "in the basket" predicate, seeded layouts around
a basket, slots inside it and the expert step that drops a prop into it.

A basket is an open box (a floor and four walls, :func:`sim.tasks.objects.add_tray`) with woven bands
drawn on its walls. A welded basket is a fixture, so the IK keeps the fingers off its walls; a free one
(``free=True``) can be pushed and tipped, which is why its predicates work in the basket's own frame.
Props are dropped in from just above the rim, as a person lets go over a basket, so the fingers never
reach between a free basket's walls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import mujoco
import numpy as np

from sim import scene
from sim.errors import SimError
from sim.tasks import objects, predicates
from sim.tasks.primitives import (
    ArmFrame,
    PickPlaceParams,
    Segment,
    arm_frames,
    base_point,
    best_arm,
    home_both,
    pick_place_body,
    ready_both,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

# A dropped prop's origin may rest this far above the rim (stacked on another prop) and still count as in.
ABOVE_RIM = 0.03
# A basket tilted further than this has spilled: nothing counts as lying in it.
SPILL_TILT = np.deg2rad(25.0)
DROP_CLEARANCE = 0.015  # a prop's underside above the rim when the fingers let go


@dataclass(frozen=True)
class BasketShape:
    """Dimensions of a basket (metres); its body frame sits at the centre of the floor's underside."""

    inner_half: tuple[float, float] = (0.09, 0.09)  # (x, y) half extents of the usable floor
    wall_height: float = 0.055
    wall: float = 0.006
    floor: float = 0.005

    def __post_init__(self) -> None:
        if min(self.inner_half) <= 0 or self.wall_height <= 0 or self.wall <= 0 or self.floor <= 0:
            raise SimError(f"basket dimensions must be positive, got {self}")

    @property
    def rim(self) -> float:
        """Height of the rim above the floor's underside."""
        return self.floor + self.wall_height

    @property
    def outer_half(self) -> tuple[float, float]:
        return self.inner_half[0] + self.wall, self.inner_half[1] + self.wall


def add_basket(
    parent: mujoco.MjsBody,
    name: str,
    pos: objects.Vec,
    shape: BasketShape = BasketShape(),
    rgba: str | objects.Vec = "wood",
    *,
    yaw: float = 0.0,
    free: bool = False,
    mass: float = 0.35,
    band_rgba: str | objects.Vec = "brown",
) -> mujoco.MjsBody:
    """A basket whose floor's underside is centred at ``pos``; ``free`` gives it a free joint and ``mass``."""
    body = objects.add_tray(
        parent,
        name,
        pos,
        shape.inner_half,
        rgba,
        wall_height=shape.wall_height,
        wall=shape.wall,
        floor=shape.floor,
        yaw=yaw,
        free=free,
        mass=mass if free else None,
    )
    _add_weave(body, name, shape, objects.color(band_rgba))
    return body


def _add_weave(body: mujoco.MjsBody, name: str, shape: BasketShape, rgba: list[float]) -> None:
    """Two darker bands around the outside of the walls (visual only): it reads as a basket, not a tray."""
    ox, oy = shape.outer_half
    t = 0.0015  # band thickness, proud of the wall
    for k, frac in enumerate((0.35, 0.8)):
        z = shape.floor + frac * shape.wall_height
        bands = {
            "px": ([ox + t / 2, 0, z], [t / 2, oy + t, 0.004]),
            "nx": ([-ox - t / 2, 0, z], [t / 2, oy + t, 0.004]),
            "py": ([0, oy + t / 2, z], [ox + t, t / 2, 0.004]),
            "ny": ([0, -oy - t / 2, z], [ox + t, t / 2, 0.004]),
        }
        for side, (bpos, bsize) in bands.items():
            objects._geom(body, f"{name}/band{k}_{side}", mujoco.mjtGeom.mjGEOM_BOX, bsize, rgba, None, pos=bpos)


# --- predicates ----------------------------------------------------------------------------------------


def tilt(view: "SimView", body: str) -> float:
    """Angle [rad] between a body's z axis and the world's vertical."""
    return float(np.arccos(np.clip(view.body_rot(body)[2, 2], -1.0, 1.0)))


def in_basket_frame(view: "SimView", basket: str, point_world: Sequence[float]) -> np.ndarray:
    """(3,) a world point in the basket's frame (origin at the floor's underside)."""
    return view.body_rot(basket).T @ (np.asarray(point_world, dtype=float) - view.body_pos(basket))


def in_basket(view: "SimView", body: str, basket: str, shape: BasketShape) -> bool:
    """``body`` lies released inside the walls of an upright ``basket``.

    Its origin must be within the walls, above the floor and at most ``ABOVE_RIM`` over the rim
    (a prop resting on another counts; one held high over the basket, or floating there, does not).
    """
    local = in_basket_frame(view, basket, view.body_pos(body))
    ix, iy = shape.inner_half
    return (
        abs(float(local[0])) <= ix
        and abs(float(local[1])) <= iy
        and shape.floor < float(local[2]) < shape.rim + ABOVE_RIM
        and tilt(view, basket) < SPILL_TILT
        and predicates.held_by(view, body) is None
    )


# --- layouts -------------------------------------------------------------------------------------------


def scatter_outside(
    rng: np.random.Generator,
    n: int,
    lo: Sequence[float],
    hi: Sequence[float],
    min_dist: float,
    keepout_center: Sequence[float],
    keepout_half: Sequence[float],
    tries: int = 2000,
) -> np.ndarray:
    """(n, 2) points in the box ``[lo, hi]``, pairwise ``min_dist`` apart and outside an axis-aligned rectangle.

    Rejection sampling, as :func:`sim.tasks.placement.scatter`, with a rectangular keep-out (the basket
    and room for the fingers around it) instead of a round one.
    """
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    c, h = np.asarray(keepout_center[:2], dtype=float), np.asarray(keepout_half[:2], dtype=float)
    for _ in range(20):
        out: list[np.ndarray] = []
        for _ in range(tries):
            p = rng.uniform(lo_a, hi_a)
            if np.all(np.abs(p - c) < h) or any(np.linalg.norm(p - q) < min_dist for q in out):
                continue
            out.append(p)
            if len(out) == n:
                return np.array(out)
    raise SimError(
        f"could not place {n} props {min_dist} m apart in {lo_a.tolist()}..{hi_a.tolist()} "
        f"outside the keep-out {c.tolist()} +- {h.tolist()}"
    )


def slots(shape: BasketShape, n: int) -> np.ndarray:
    """(n, 2) drop points in the basket's frame, spread over its floor (n <= 4)."""
    if not 1 <= n <= 4:
        raise SimError(f"a basket has slots for 1 to 4 props, asked for {n}")
    dx, dy = 0.45 * shape.inner_half[0], 0.45 * shape.inner_half[1]
    if n == 1:
        return np.zeros((1, 2))
    if n == 2:
        return np.array([[0.0, dy], [0.0, -dy]])
    if n == 3:
        return np.array([[-dx, dy], [-dx, -dy], [dx, 0.0]])
    return np.array([[-dx, dy], [dx, dy], [-dx, -dy], [dx, -dy]])


# --- the expert ----------------------------------------------------------------------------------------


def drop_target(
    view: "SimView", basket: str, shape: BasketShape, local_xy: Sequence[float], half_height: float
) -> np.ndarray:
    """(3,) base-frame point for a prop's origin when let go over slot ``local_xy``: its underside just above the rim.

    Taken from the basket's pose when the plan is made (the first tick), so a turned basket is aimed at too.
    """
    rim_local = np.array([float(local_xy[0]), float(local_xy[1]), shape.rim])
    world = view.body_pos(basket) + view.body_rot(basket) @ rim_local
    return base_point(view, world + [0.0, 0.0, DROP_CLEARANCE + half_height])


def nearest_slot(frame: ArmFrame, free_slots: dict[int, np.ndarray]) -> int:
    """The free slot (index -> base-frame point) nearest the arm's mount: the shortest reach over the rim."""
    return min(free_slots, key=lambda k: frame.reach(free_slots[k]))


def drop_in(
    frame: ArmFrame, body: str, target_base: Sequence[float], p: PickPlaceParams, symmetry: float
) -> list[Segment]:
    """Top-down pick of ``body`` and release with its origin at ``target_base`` (over the basket)."""
    # pick_place_body lowers to grasp_dz + release_dz above the place point: aim that much lower.
    at = np.asarray(target_base, dtype=float) - [0.0, 0.0, p.release_dz]
    return pick_place_body(frame, body, at, p, symmetry)


def layout_around(rng: np.random.Generator, n: int, shape: BasketShape, min_dist: float = 0.085) -> dict:
    """A basket mid-table (a little jittered and turned) and ``n`` prop positions around it, in world xy.

    Mid-table, both arms reach the basket; the props spread over the whole workspace outside a
    square keep-out that covers the turned basket plus room for the open fingers beside its walls.
    """
    ws = scene.WORKSPACE
    center = np.array([rng.uniform(0.56, 0.6), rng.uniform(-0.03, 0.03)])
    yaw = float(rng.uniform(-0.3, 0.3))
    keep = float(np.hypot(*shape.outer_half)) + 0.045
    props = scatter_outside(
        rng, n, [ws.x[0] - 0.02, ws.y[0]], [ws.x[1] + 0.02, ws.y[1]], min_dist, center, [keep, keep]
    )
    return {"basket": center.round(4).tolist(), "basket_yaw": round(yaw, 4), "props": props.round(4).tolist()}


def drop_plan(
    view: "SimView",
    bodies: Sequence[str],
    half_heights: Sequence[float],
    symmetries: Sequence[float],
    shape: BasketShape,
    p: PickPlaceParams,
    basket: str = "basket",
) -> list:
    """The whole plan: each body dropped into its own slot of ``basket`` by the arm nearer to it, then home.

    Each arm takes the free slot nearest its mount, so neither reaches across the basket. Both arms
    pass their :class:`Ready` pose on the way home: turning the wrist back while still stretched over the
    basket can run the elbow into its limit (seen on ``mobile_aloha``, whose mounts sit farther back).
    """
    frames = arm_frames(view)
    local = slots(shape, len(bodies))
    rot = view.body_rot(basket)
    rim = view.body_pos(basket) + rot @ [0.0, 0.0, shape.rim]
    free = {k: base_point(view, rim + rot @ [*xy, 0.0]) for k, xy in enumerate(local)}
    steps = []
    for body, half, sym in zip(bodies, half_heights, symmetries):
        arm, _ = best_arm(frames, [base_point(view, view.body_pos(body))])
        k = nearest_slot(frames[arm], free)
        del free[k]
        target = drop_target(view, basket, shape, local[k], half)
        steps.append((arm, drop_in(frames[arm], body, target, p, sym)))
    return with_retreats([ready_both(), *steps, ready_both(), home_both()])
