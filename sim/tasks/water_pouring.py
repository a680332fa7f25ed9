"""Water Pouring: set the cup on the coaster, pour the kettle's water into it, put the kettle back.

Rubric (report appendix): move cup (2), kettle (2), pour (3), set down (2), retract (1).

The water is :data:`~sim.tasks.granules.WATER`: 30 frictionless spheres inside a lidded kettle, which
leave it only through the spout (a gap in the wall under the lid with a channel outside). "Move
cup" is the cup standing released on the coaster; "kettle" the kettle held, lifted, with its spout
over the cup; "pour" at least :data:`POUR_SHARE` of the water inside the cup; "set down" the
released kettle standing upright on the table again (after it was brought to the cup); "retract"
both arms home with empty hands.

Simplification: the spout is a quarter turn from the handle (a side-pouring kettle), so the hand
that holds the handle pours by rolling its wrist about its own approach axis, the ViperX's most
reliable rotation. The expert turns the kettle about the spout's tip (:class:`~sim.tasks.tilt.TiltAbout`),
as a person keeps the spout over the cup while tipping.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import granules, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_backward, ee_offset, site_pos
from sim.tasks.kettle import KETTLE, add_kettle, handle_grasp, spout_world
from sim.tasks.objects import add_patch
from sim.tasks.primitives import (
    CLOSED,
    OPEN,
    Grip,
    Home,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    pick_place_body,
    ready_both,
    with_retreats,
)
from sim.tasks.tilt import TiltAbout
from sim.tasks.vessels import VesselShape, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

CUP = VesselShape(radius=0.028, height=0.08, wall=0.0035, floor=0.006, segments=14)
WATER = granules.WATER
POUR_SHARE = 0.5
COASTER_HALF = 0.04
COASTER_TOL = 0.03  # cup axis within this of the coaster's centre
LIFT = 0.03
SPOUT_OVER_CUP = CUP.radius + 0.015  # horizontal spout-to-cup-axis distance that counts as "above the cup"
UPRIGHT = np.cos(np.deg2rad(12.0))
# Aloha's arm mounts (world xy), which the kettle's handle is turned towards.
MOUNTS = {"left": (0.5, 0.469), "right": (0.5, -0.469)}
# Top-down grasp across the cup's body, fingertips 4 cm above the table.
CUP_GRASP = PickPlaceParams(grasp_dz=0.054, hover=0.10, close_time=0.6)
POUR_HEIGHT = 0.05  # spout tip above the cup's rim while pouring
POUR_ANGLE = np.deg2rad(140.0)
FIRST_TILT = np.deg2rad(60.0)  # before any water leaves
POUR_DROP = 0.03  # how far the spout comes down while the water runs
SPOUT_BACK = 0.01  # spout tip this far short of the cup's axis, towards the kettle
CARRY = 0.16  # kettle floor this far above the table in transit: clear of the cup's rim


def cup_rim(view: "SimView") -> np.ndarray:
    return view.body_pos("cup") + view.body_rot("cup")[:, 2] * CUP.height


def water_in_cup(view: "SimView") -> int:
    names = granules.granule_names("water", WATER.count)
    return granules.count_in_cylinder(view, names, "cup", CUP.inner_radius, 0.0, CUP.height + WATER.radius)


def pouring_arm(layout: Layout) -> str:
    return "right" if layout.params["side"] > 0 else "left"


@register
class WaterPouring(Task):
    name = "water_pouring"
    title = "Water Pouring"
    category = "fine-grained"
    description = "Pour water from kettle into cup"
    robots = ("aloha",)
    steps = (
        RubricStep("move_cup", 2.0, "move cup"),
        RubricStep("kettle", 2.0, "kettle"),
        RubricStep("pour", 3.0, "pour"),
        RubricStep("set_down", 2.0, "set down"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 1100

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        # side +1: the right arm pours (kettle on its side of the middle), the left arm brings the cup.
        side = float(rng.choice([-1.0, 1.0]))
        # The coaster sits on the side of the kettle its spout faces (towards the operator for the right
        # arm, away for the left), where the pouring hand holds the kettle well inside its reach.
        # Across the middle from the pouring arm, so that its hand, out at the handle, stays well in reach.
        coaster = np.array([0.5 - side * rng.uniform(0.035, 0.07), side * rng.uniform(0.02, 0.06)])
        cup = np.array([rng.uniform(0.4, 0.6), side * rng.uniform(0.15, 0.2)])
        # Far enough that the spout (8.5 cm out) clears the fingers setting the cup down.
        kettle = np.array([coaster[0] + side * rng.uniform(0.15, 0.18), -side * rng.uniform(-0.02, 0.04)])
        arm = "right" if side > 0 else "left"
        to_mount = np.asarray(MOUNTS[arm]) - kettle
        # The body's -x (its handle) faces the pouring arm's mount, give or take.
        yaw = float(np.arctan2(-to_mount[1], -to_mount[0])) + rng.uniform(-0.2, 0.2)
        return Layout(
            seed,
            {
                "side": side,
                "coaster": coaster.round(4).tolist(),
                "cup": cup.round(4).tolist(),
                "kettle": kettle.round(4).tolist(),
                "kettle_yaw": round(yaw, 4),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        p = layout.params
        add_patch(spec.worldbody, "coaster", [*p["coaster"], z], [COASTER_HALF, COASTER_HALF], (0.55, 0.4, 0.3, 1.0))
        add_vessel(spec.worldbody, "cup", [*p["cup"], z], CUP, "white", mass=0.05, inner_rgba=(0.8, 0.85, 0.9, 1.0))
        kettle = add_kettle(spec.worldbody, "kettle", [*p["kettle"], z], p["kettle_yaw"], KETTLE, "red")
        rot = np.array(kettle.quat)  # (4,) wxyz
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, rot)
        pts = granules.fill_points(WATER.count, WATER.radius, *(2 * [KETTLE.inner_radius / np.sqrt(2)]))
        pts[:, 2] += KETTLE.floor
        granules.add_granules(spec.worldbody, "water", [*p["kettle"], z], mat.reshape(3, 3), pts, WATER)

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Put the cup on the coaster and pour the water from the kettle into it.",
            steps=(
                "Move the cup onto the coaster.",
                "Pick up the kettle by its handle and bring it above the cup.",
                "Tilt the kettle to pour the water into the cup.",
                "Set the kettle back down on the table.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Pour the kettle's water into the cup after placing the cup on the coaster.",
                "Fill the cup from the kettle, with the cup standing on the coaster.",
                "Set the cup on the coaster, then pour it a cup of water from the kettle.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        cup = view.body_pos("cup")
        cup_up = view.body_rot("cup")[2, 2] > UPRIGHT
        coaster = np.asarray(layout.params["coaster"])
        if (
            cup_up
            and predicates.held_by(view, "cup") is None
            and float(cup[2]) < z + 0.01
            and np.linalg.norm(cup[:2] - coaster) < COASTER_TOL
        ):
            done.add("move_cup")
        kettle = view.body_pos("kettle")
        held = predicates.held_by(view, "kettle")
        spout = spout_world(view, "kettle")
        rim = cup_rim(view)
        if (
            held is not None
            and float(kettle[2]) > z + LIFT
            and float(spout[2]) > float(rim[2])
            and np.linalg.norm(spout[:2] - cup[:2]) < SPOUT_OVER_CUP
        ):
            done.add("kettle")
        if cup_up and water_in_cup(view) >= POUR_SHARE * WATER.count:
            done.add("pour")
        if (
            "kettle" in scored | done
            and held is None
            and view.body_rot("kettle")[2, 2] > UPRIGHT
            and float(kettle[2]) < z + 0.01
        ):
            done.add("set_down")
        others = {s.key for s in self.steps} - {"retract"}
        if others <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), ["cup", "kettle"]):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT
        pour_arm = pouring_arm(layout)
        cup_arm = "left" if pour_arm == "right" else "right"

        def plan(view: "SimView"):
            frames = arm_frames(view)
            coaster = base_point(view, [*layout.params["coaster"], z])
            cup_steps = pick_place_body(frames[cup_arm], "cup", coaster, CUP_GRASP, symmetry=0.0)
            return with_retreats(
                [
                    ready_both(),
                    (cup_arm, cup_steps),
                    {cup_arm: [Home()], pour_arm: pour_segments(view, pour_arm)},
                    {arm: [Home()] for arm in frames},
                ]
            )

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def pour_segments(view: "SimView", arm: str) -> list[Segment]:
    """Take the kettle by its handle, pour into the cup, and put the kettle back where it stood."""
    home_xy = view.body_pos("kettle")[:2].copy()
    return [*take_handle_segments(arm), *tip_segments(arm), *put_back_segments(arm, home_xy)]


def take_handle_segments(arm: str) -> list[Segment]:
    """Pinch the handle from outside (a horizontal grasp) and lift the kettle clear of the cup's rim."""
    grasp: dict[str, np.ndarray] = {}

    def behind_handle(dz: float):
        # Resolved when the arm sets off, so the grasp aims at where the kettle stands by then.
        def fn(v: "SimView") -> np.ndarray:
            if dz > 0:
                grasp["at"], grasp["rot"] = handle_grasp(v, "kettle", arm)
            return grasp["at"] - 0.09 * grasp["rot"][:, 0] + [0.0, 0.0, dz]

        return fn

    return [
        # From the rest pose (pointing forward) the horizontal grasp is a small turn of the wrist.
        Home(),
        Move(behind_handle(0.10), lambda v: grasp["rot"], gripper=OPEN, speed=0.3, angular_speed=1.5),
        Move(behind_handle(0.0), None, speed=0.2),
        Move(lambda v: grasp["at"], None, speed=0.1, tol=0.006),
        Grip(CLOSED, 0.7),
        Move(ee_offset(arm, (0.0, 0.0, CARRY)), None, speed=0.15),
    ]


def _over_cup(dz: float):
    """World point callable: ``dz`` above the cup's rim, a little short of its axis towards the kettle
    (the stream leaves the spout moving outwards)."""

    def fn(v: "SimView") -> np.ndarray:
        rim = cup_rim(v)
        back = v.body_pos("kettle")[:2] - rim[:2]
        return rim + [*(SPOUT_BACK * back / np.linalg.norm(back)), dz]

    return fn


def tip_segments(arm: str) -> list[Segment]:
    """Bring the spout over the cup and tip the kettle about the spout's tip, then turn it back."""
    tilt: dict[str, np.ndarray] = {}

    def spout_b(v: "SimView") -> np.ndarray:
        return base_point(v, spout_world(v, "kettle"))

    def tilt_axis(v: "SimView") -> np.ndarray:
        # Tip the top towards the spout's side: about up x (horizontal spout direction).
        out = base_point(v, spout_world(v, "kettle")) - base_point(v, v.body_pos("kettle"))
        out[2] = 0.0
        tilt["axis"] = np.cross([0.0, 0.0, 1.0], out / np.linalg.norm(out))
        return tilt["axis"]

    def turn(angle: float, speed: float, hold: float = 0.0, dz: float = 0.0) -> TiltAbout:
        return TiltAbout(spout_b, lambda v: tilt["axis"], angle, angular_speed=speed, hold=hold, shift=(0.0, 0.0, dz))

    spout = site_pos("kettle/spout")
    return [
        Move(carry_target(arm, spout, _over_cup(CARRY)), None, speed=0.2),
        Move(carry_target(arm, spout, _over_cup(POUR_HEIGHT)), None, speed=0.1, tol=0.006),
        # Past the first turn the spout's tip is the kettle's lowest point, so it can come down towards
        # the rim, where the water drops a short way into the cup.
        TiltAbout(spout_b, tilt_axis, FIRST_TILT, angular_speed=0.9),
        turn(POUR_ANGLE - FIRST_TILT, 0.5, hold=1.2, dz=-POUR_DROP),
        turn(-(POUR_ANGLE - FIRST_TILT), 1.0, dz=POUR_DROP),
        turn(-FIRST_TILT, 1.2),
    ]


def put_back_segments(arm: str, home_xy: np.ndarray) -> list[Segment]:
    """Set the kettle down at ``home_xy`` (world), let go and back the hand out of the handle."""
    z = scene.TABLE_HEIGHT

    def kettle_home(dz: float):
        return lambda v: np.array([home_xy[0], home_xy[1], z + dz])

    return [
        Move(ee_offset(arm, (0.0, 0.0, 0.06)), None, speed=0.15),
        Move(carry_target(arm, body_origin("kettle"), kettle_home(0.08)), None, speed=0.2),
        Move(carry_target(arm, body_origin("kettle"), kettle_home(0.004)), None, speed=0.08, tol=0.006),
        Grip(OPEN, 0.5),
        Move(ee_backward(arm, 0.09), None, speed=0.15, tol=0.015, timeout=1.0),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]
