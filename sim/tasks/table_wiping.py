"""Table Wiping: pick up the cloth and wipe the grease stains off the table, then put it down.

Rubric (report appendix): approach (2), pick up (2), wipe all (5), return (1).

"Approach" is a gripper within :data:`APPROACH_RADIUS` of the cloth; "pick up" the cloth held and
lifted; "wipe all" every stain spot wiped; "return" the cloth let go and both arms back at rest.

Stains are spots of grease (visual only) on mocap bodies. A spot is wiped once the cloth touches
the table with the spot under it; a wiped spot's body sinks into the table top, so the cameras stop
seeing it. Keeping that in ``mocap_pos`` (part of MuJoCo's integration state) rather than in geom
colours means a reset clears it and a logged physics state re-renders with exactly the stains it
had. :meth:`TableWiping.evaluate`, which the env calls every control tick, is the stains' only
update: it is where wiping happens, and it reads only the cloth's pose and contacts.

Simplification: the cloth is a folded cloth pad, a soft-contact thin box, not a flex cloth: a
flex cloth adds three DoFs per vertex to the scene, which the arms' IK (it solves over every DoF)
pays for every tick, and a pinched flex corner dragged over the table is not yet stable at the
env's control rate here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_offset
from sim.tasks.objects import Contact, add_box
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    body_point,
    body_yaw_base,
    grasp_yaw,
    home_both,
    pick,
    ready_both,
    top_down_rot,
    with_retreats,
)
from sim.view import CONTACT_TOLERANCE

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

CLOTH_HALF = (0.04, 0.028, 0.01)  # a folded cloth: 8 x 5.6 cm, 2 cm thick
# Soft, and slippery on the table (priority over its friction 1) but not in the fingers (their 1.5 wins).
CLOTH_CONTACT = Contact(friction=(0.4, 0.005, 0.0001), condim=4, solref=(0.01, 1.0))
N_STAINS = 2
SPOT_RADIUS = 0.012
SPOT_PITCH = 0.02
SPOT_SINK = 0.01  # how far a wiped spot sinks below the table top
APPROACH_RADIUS = 0.06
LIFT = 0.03
CONTACT_MARGIN = 0.002  # a spot counts as under the cloth this far inside its edge
# Fingertips 6 mm above the table, pinching the cloth across its narrow side.
GRASP = PickPlaceParams(grasp_dz=0.01, hover=0.10, close_time=0.6)
WIPE_SPEED = 0.08


def spot_names(layout: Layout) -> list[str]:
    return [f"stain{i}/spot{k}" for i, stain in enumerate(layout.params["stains"]) for k in range(len(stain))]


def spot_points(layout: Layout) -> np.ndarray:
    """(n, 2) world xy of every stain spot, in :func:`spot_names` order."""
    return np.array([xy for stain in layout.params["stains"] for xy in stain])


def _stain(rng: np.random.Generator, centre: np.ndarray) -> list[list[float]]:
    """A blob of 5-7 spots on a hexagonal grid, within an ellipse turned at random."""
    pts = np.array(
        [[(i + 0.5 * (j % 2)) * SPOT_PITCH, j * SPOT_PITCH * 0.87] for i in range(-2, 3) for j in range(-2, 3)]
    )  # (25, 2)
    a, b = rng.uniform(0.03, 0.045), rng.uniform(0.018, 0.026)
    turn = rng.uniform(0, np.pi)
    c, s = np.cos(turn), np.sin(turn)
    local = pts @ np.array([[c, s], [-s, c]])  # (25, 2) in the ellipse's frame
    inside = pts[(local[:, 0] / a) ** 2 + (local[:, 1] / b) ** 2 <= 1.0]
    keep = inside[rng.permutation(len(inside))[: int(rng.integers(5, 8))]]
    return (centre + keep).round(4).tolist()


def cloth_touches_table(view: "SimView") -> bool:
    """The cloth's lowest corner is within :data:`CONTACT_TOLERANCE` of the table top.

    Not ``view.in_contact``: MuJoCo lists a contact only once the geoms penetrate (their margin is
    0), so a stroke gliding 0.1 mm over the table flickered in and out of contact and spots under it
    were missed. A margin would make MuJoCo list it, but it also holds the cloth off the table by as
    much (measured: a box rests 0.89 mm higher with a 1 mm margin, whatever its gap).
    """
    half = np.asarray(CLOTH_HALF)
    bottom = view.body_pos("cloth")[2] - np.abs(view.body_rot("cloth")[2]) @ half  # lowest corner's z
    # From below: a soft contact sinks a few millimetres at most; further down, a dropped cloth is
    # under the table top, not on it.
    return bool(scene.TABLE_HEIGHT - 0.01 < bottom < scene.TABLE_HEIGHT + CONTACT_TOLERANCE)


def cloth_on_table_over(view: "SimView", points: np.ndarray) -> np.ndarray:
    """(n,) which of the world xy ``points`` lie under the cloth while it touches the table."""
    if not cloth_touches_table(view):
        return np.zeros(len(points), dtype=bool)
    rel = np.c_[points - view.body_pos("cloth")[:2], np.zeros(len(points))]  # (n, 3)
    local = rel @ view.body_rot("cloth")  # (n, 3) in the cloth's frame
    half = np.asarray(CLOTH_HALF[:2]) - CONTACT_MARGIN
    return np.all(np.abs(local[:, :2]) < half, axis=1)


def wiped(view: "SimView", layout: Layout) -> np.ndarray:
    """(n,) which spots have been wiped off (their bodies sunk into the table)."""
    ids = [view.model.body(n).mocapid[0] for n in spot_names(layout)]
    return view.data.mocap_pos[ids, 2] < scene.TABLE_HEIGHT - SPOT_SINK / 2


def wipe(view: "SimView", layout: Layout) -> None:
    """Sink the spots the cloth is wiping now."""
    under = cloth_on_table_over(view, spot_points(layout))
    for name in np.asarray(spot_names(layout))[under]:
        view.data.mocap_pos[view.model.body(name).mocapid[0], 2] = scene.TABLE_HEIGHT - SPOT_SINK


@register
class TableWiping(Task):
    name = "table_wiping"
    title = "Table Wiping"
    category = "rigid"
    description = "Pick up cloth and wipe grease stains"
    robots = ("aloha",)
    steps = (
        RubricStep("approach", 2.0, "approach"),
        RubricStep("pick_up", 2.0, "pick up"),
        RubricStep("wipe_all", 5.0, "wipe all"),
        RubricStep("return", 1.0, "return"),
    )
    max_steps = 800

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        side = float(rng.choice([-1.0, 1.0]))  # +1: the cloth on the left, taken by the left arm
        cloth = np.array([rng.uniform(0.42, 0.58), side * rng.uniform(0.15, 0.2)])
        # Stains from the middle of the table towards the cloth's side, apart from each other.
        centres = []
        while len(centres) < N_STAINS:
            c = np.array([rng.uniform(0.4, 0.6), side * rng.uniform(-0.08, 0.08)])
            if all(np.linalg.norm(c - o) > 0.1 for o in centres):
                centres.append(c)
        return Layout(
            seed,
            {
                "side": side,
                "cloth": cloth.round(4).tolist(),
                "cloth_yaw": round(float(rng.uniform(-0.5, 0.5)), 4),
                "stains": [_stain(rng, c) for c in centres],
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        p = layout.params
        add_box(
            spec.worldbody,
            "cloth",
            [*p["cloth"], z + CLOTH_HALF[2]],
            CLOTH_HALF,
            (0.3, 0.6, 0.85, 1.0),
            yaw=p["cloth_yaw"],
            mass=0.03,
            contact=CLOTH_CONTACT,
        )
        spec.geom("cloth/box").priority = 1
        for name, (x, y) in zip(spot_names(layout), spot_points(layout), strict=True):
            body = spec.worldbody.add_body(name=name, pos=[float(x), float(y), z + 0.0003], mocap=True)
            geom = body.add_geom(
                name=f"{name}/grease",
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[SPOT_RADIUS, 0.0003, 0.0],
                rgba=[0.22, 0.17, 0.06, 0.95],
            )
            geom.contype = 0
            geom.conaffinity = 0
            geom.group = 1

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Pick up the cloth and wipe the grease stains off the table.",
            steps=(
                "Reach for the cloth.",
                "Pick up the cloth.",
                "Wipe every grease stain with the cloth.",
                "Put the cloth down and return both arms to their rest pose.",
            ),
            paraphrases=(
                "Clean the grease spots off the table with the cloth.",
                "Use the cloth to wipe the table until the stains are gone.",
                "Take the cloth and scrub away the greasy stains.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        wipe(view, layout)
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        cloth = view.body_pos("cloth")
        if any(predicates.ee_near(view, arm, cloth, APPROACH_RADIUS) for arm in view.robot.arms):
            done.add("approach")
        if predicates.lifted(view, "cloth", z + CLOTH_HALF[2], LIFT):
            done.add("pick_up")
        if np.all(wiped(view, layout)):
            done.add("wipe_all")
        if {"approach", "pick_up", "wipe_all"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), ["cloth"]
        ):
            done.add("return")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        arm = "left" if layout.params["side"] > 0 else "right"

        def plan(view: "SimView"):
            frames = arm_frames(view)
            return with_retreats([ready_both(), {arm: wipe_segments(view, frames[arm], layout)}, home_both()])

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def wipe_order(points: np.ndarray, start: np.ndarray) -> list[int]:
    """Indices of ``points`` (n, 2) in nearest-neighbour order from ``start``: a short scrubbing path."""
    left = list(range(len(points)))
    order, at = [], np.asarray(start, dtype=float)
    while left:
        k = min(left, key=lambda i: float(np.linalg.norm(points[i] - at)))
        order.append(k)
        left.remove(k)
        at = points[k]
    return order


def wipe_segments(view: "SimView", frame: ArmFrame, layout: Layout) -> list[Segment]:
    """Pick the cloth up, rub it over every spot, and put it back down where it lay."""
    arm = frame.arm
    z = scene.TABLE_HEIGHT
    start = view.body_pos("cloth").copy()

    def grasp_rot(v: "SimView") -> np.ndarray:
        at = base_point(v, v.body_pos("cloth"))
        # Fingers close across the cloth's narrow side (its body y).
        return top_down_rot(grasp_yaw(body_yaw_base(v, "cloth") + np.pi / 2, frame.yaw_at(at), np.pi))

    def cloth_at(xy, dz: float):
        point = np.array([xy[0], xy[1], z + CLOTH_HALF[2] + dz])
        return carry_target(arm, body_origin("cloth"), lambda v: point)

    segments: list[Segment] = list(pick(body_point("cloth"), grasp_rot, GRASP))
    at = start[:2]
    for stain in layout.params["stains"]:
        pts = np.asarray(stain)
        order = wipe_order(pts, at)
        first = pts[order[0]]
        segments += [Move(cloth_at(first, 0.05), None, speed=0.25), Move(cloth_at(first, 0.0), None, speed=0.1)]
        segments += [Move(cloth_at(pts[k], 0.0), None, speed=WIPE_SPEED, tol=0.006, timeout=1.0) for k in order]
        segments.append(Move(cloth_at(pts[order[-1]], 0.05), None, speed=0.15))
        at = pts[order[-1]]
    segments += [
        Move(cloth_at(start[:2], 0.05), None, speed=0.25),
        Move(cloth_at(start[:2], 0.003), None, speed=0.1, tol=0.006),
        Grip(OPEN, 0.4),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]
    return segments
