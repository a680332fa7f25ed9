"""Spoon-in-Bowl: bring the bowl to the table's centre, then put the spoon in it.

Rubric (report appendix): bowl (2), move (2), spoon (2), place in bowl (3), retract (1).

"Bowl" is a gripper grasping or touching the bowl; "move" the bowl standing within ``CENTER_TOL`` of
the centre; "spoon" the spoon grasped and lifted; "place in bowl" the released spoon's head inside
the bowl (within its inner radius, below the rim). The expert pinches the bowl's rim and slides it
over the table, since a bowl carried by one point of its rim would tip.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import carry_target, ee_offset, site_pos
from sim.tasks.objects import Contact
from sim.tasks.primitives import (
    CLOSED,
    OPEN,
    ArmFrame,
    Grip,
    Home,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    best_arm,
    grasp_yaw,
    home_both,
    pick,
    top_down_rot,
)
from sim.tasks.vessels import VesselShape, add_spoon, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

BOWL = VesselShape(radius=0.075, height=0.05, wall=0.006, floor=0.006, segments=12)
# The bowl slides on the table (its friction governs that pair) but the fingers' 1.5 wins the pinch.
BOWL_CONTACT = Contact(friction=(0.4, 0.005, 0.0001))
CENTER_TOL = 0.03
HANDLE_HALF = (0.06, 0.009, 0.011)
HEAD_HALF = (0.03, 0.022, 0.008)
SPOON_LIFT = 0.03
# EE 1.5 mm above the handle's middle: fingertips (1.4 cm beyond the EE) stay 1 cm above the table.
SPOON_GRASP = PickPlaceParams(grasp_dz=0.0015, hover=0.10, close_time=0.6)
RIM_PINCH_DEPTH = 0.004  # EE this far below the rim top while pinching the wall


def center() -> tuple[float, float]:
    """The middle of the shared workspace (world xy); read lazily because ``sim.scene`` imports this package."""
    return float(np.mean(scene.WORKSPACE.x)), float(np.mean(scene.WORKSPACE.y))


def bowl_center(view: "SimView") -> np.ndarray:
    return view.body_pos("bowl")  # centre of the floor's underside


def spoon_head(view: "SimView") -> np.ndarray:
    return view.data.site("spoon/head").xpos.copy()


def spoon_in_bowl(view: "SimView") -> bool:
    head = spoon_head(view)
    bowl = bowl_center(view)
    axis = view.body_rot("bowl")[:, 2]
    rel = head - bowl
    along = float(rel @ axis)
    radial = float(np.linalg.norm(rel - along * axis))
    return radial < BOWL.inner_radius - 0.01 and 0.0 < along < BOWL.height


def touching_bowl(view: "SimView") -> bool:
    return any(view.in_contact(finger, "bowl") for arm in view.robot.arms.values() for finger in arm.finger_bodies)


@register
class SpoonInBowl(Task):
    name = "spoon_in_bowl"
    title = "Spoon-in-Bowl"
    category = "rigid"
    description = "Move bowl to center, place spoon in bowl"
    steps = (
        RubricStep("bowl", 2.0, "bowl"),
        RubricStep("move", 2.0, "move"),
        RubricStep("spoon", 2.0, "spoon"),
        RubricStep("place", 3.0, "place in bowl"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 900

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        side = float(rng.choice([-1.0, 1.0]))  # +1: bowl on the left, spoon on the right
        cx, cy = center()
        bowl = [cx + rng.uniform(-0.05, 0.05), cy + side * rng.uniform(0.13, 0.18)]
        spoon = [cx + rng.uniform(-0.06, 0.02), cy - side * rng.uniform(0.17, 0.21)]
        # The head points roughly towards the table's centre, as if the spoon had been put down beside a bowl.
        toward = float(np.arctan2(cy - spoon[1], cx - spoon[0]))
        return Layout(
            seed,
            {
                "side": side,
                "bowl": np.round(bowl, 4).tolist(),
                "bowl_yaw": round(float(rng.uniform(0.0, 2 * np.pi / BOWL.segments)), 4),
                "spoon": np.round(spoon, 4).tolist(),
                "spoon_yaw": round(toward + float(rng.uniform(-0.5, 0.5)), 4),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        bx, by = layout.params["bowl"]
        yaw = layout.params["bowl_yaw"]
        add_vessel(
            spec.worldbody,
            "bowl",
            [bx, by, z],
            BOWL,
            (0.85, 0.35, 0.2, 1.0),
            mass=0.12,
            quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
            contact=BOWL_CONTACT,
            priority=1,
            inner_rgba=(0.95, 0.9, 0.8, 1.0),
        )
        sx, sy = layout.params["spoon"]
        # The sampled spot is the handle's centre (the body origin), where the fingers will close.
        add_spoon(
            spec.worldbody,
            "spoon",
            [sx, sy, z],
            "wood",
            yaw=layout.params["spoon_yaw"],
            handle_half=HANDLE_HALF,
            head_half=HEAD_HALF,
        )

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Move the bowl to the center of the table, then put the spoon in the bowl.",
            steps=(
                "Grasp the bowl by its rim.",
                "Slide the bowl to the center of the table.",
                "Pick up the spoon.",
                "Place the spoon in the bowl.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Center the bowl and drop the spoon into it.",
                "Bring the bowl to the middle of the table and put the spoon inside.",
                "Put the bowl in the center, then place the spoon in the bowl.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        if touching_bowl(view):
            done.add("bowl")
        bowl = bowl_center(view)
        upright = view.body_rot("bowl")[2, 2] > np.cos(np.deg2rad(15.0))
        if upright and np.linalg.norm(bowl[:2] - np.asarray(center())) < CENTER_TOL:
            done.add("move")
        if predicates.lifted(view, "spoon", z, SPOON_LIFT):
            done.add("spoon")
        if predicates.held_by(view, "spoon") is None and spoon_in_bowl(view):
            done.add("place")
        if {"bowl", "move", "spoon", "place"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), ["bowl", "spoon"]
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            bowl_b = view.to_base(bowl_center(view))
            bowl_arm, _ = best_arm(frames, [bowl_b])
            spoon_arm = next(a for a in frames if a != bowl_arm)
            return [
                (bowl_arm, drag_bowl_segments(view, frames[bowl_arm])),
                {bowl_arm: [Home()], spoon_arm: pick_spoon_segments(frames[spoon_arm])},
                (spoon_arm, drop_spoon_segments(spoon_arm)),
                home_both(),
            ]

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def rim_grasp(view: "SimView", frame: ArmFrame) -> tuple[np.ndarray, float]:
    """(EE point (base frame), closing yaw) pinching the middle of the wall segment nearest the arm.

    The fingers close radially across the wall; of the segments whose radial direction is closest to
    the arm's untwisted closing yaw, the one facing the arm's mount is the shorter reach.
    """
    centre = base_point(view, bowl_center(view))
    _, rot = view.to_base(view.body_pos("bowl"), view.body_rot("bowl"))
    yaw0 = float(np.arctan2(rot[1, 0], rot[0, 0]))
    ref = frame.yaw_at(centre)
    step = 2 * np.pi / BOWL.segments
    r_mid = BOWL.radius - BOWL.wall / 2
    best = None
    for k in range(BOWL.segments):
        theta = yaw0 + k * step
        radial = np.array([np.cos(theta), np.sin(theta), 0.0])
        point = centre + r_mid * radial
        twist = abs(np.angle(np.exp(1j * 2 * (theta - ref)))) / 2  # mod pi: the fingers are symmetric
        cost = twist + 0.5 * float(np.linalg.norm((point - frame.mount)[:2]))
        if best is None or cost < best[0]:
            best = (cost, point, theta)
    _, point, theta = best
    point = point.copy()
    point[2] = centre[2] + BOWL.height - RIM_PINCH_DEPTH
    return point, grasp_yaw(theta, ref, np.pi)


def drag_bowl_segments(view: "SimView", frame: ArmFrame) -> list[Segment]:
    point, yaw = rim_grasp(view, frame)
    rot = top_down_rot(yaw)
    goal = base_point(view, [*center(), scene.TABLE_HEIGHT])
    shift = goal - base_point(view, bowl_center(view))
    shift[2] = 0.0
    return [
        Move(point + [0.0, 0.0, 0.10], rot, gripper=OPEN, speed=0.3, angular_speed=1.2),
        Move(point, rot, speed=0.15, tol=0.006),
        Grip(CLOSED, 0.6),
        Move(point + shift, rot, speed=0.08, timeout=2.0),
        Grip(OPEN, 0.4),
        Move(point + shift + [0.0, 0.0, 0.10], rot, speed=0.2),
    ]


def pick_spoon_segments(frame: ArmFrame) -> list[Segment]:
    def handle_centre(v: "SimView") -> np.ndarray:
        return base_point(v, v.body_pos("spoon") + [0.0, 0.0, HANDLE_HALF[2]])

    def grasp_rot(v: "SimView") -> np.ndarray:
        _, rot = v.to_base(v.body_pos("spoon"), v.body_rot("spoon"))
        across = float(np.arctan2(rot[1, 0], rot[0, 0])) + np.pi / 2
        return top_down_rot(grasp_yaw(across, frame.yaw_at(handle_centre(v)), np.pi))

    return [
        Move(lambda v: handle_centre(v) + [0.0, 0.0, 0.16], grasp_rot, gripper=OPEN, speed=0.3, angular_speed=1.2),
        *pick(handle_centre, grasp_rot, SPOON_GRASP),
    ]


def drop_spoon_segments(arm: str) -> list[Segment]:
    def above_bowl(dz: float):
        # The head over the bowl's axis, ``dz`` above the rim.
        return lambda v: bowl_center(v) + v.body_rot("bowl")[:, 2] * (BOWL.height + dz)

    return [
        Move(carry_target(arm, site_pos("spoon/head"), above_bowl(0.08)), None, speed=0.25),
        Move(carry_target(arm, site_pos("spoon/head"), above_bowl(0.025)), None, speed=0.1),
        Grip(OPEN, 0.5),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]
