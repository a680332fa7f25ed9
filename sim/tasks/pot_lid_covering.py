"""Pot Lid Covering: pick the lid up by its knob and put it on the pot.

Rubric (report appendix): approach (2), pick up lid (3), cover (4), return (1).

"Approach" is a gripper within ``APPROACH_RADIUS`` of the knob; "cover" is the lid released and
resting on the rim, centred on the pot's axis and level. The lid has a lip under its disc that
drops inside the rim, so a lid set down close to centre seats itself, as real lids do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_offset
from sim.tasks.objects import add_box
from sim.tasks.primitives import (
    OPEN,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    arm_frames,
    best_arm,
    home_both,
    pick,
    top_down_rot,
)
from sim.tasks.vessels import VesselShape, add_lid, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

POT = VesselShape(radius=0.085, height=0.09, wall=0.006, floor=0.008, segments=16)
LID_RADIUS = 0.093
LID_LIP = 0.01  # depth of the lip below the disc: the lid rests on it on the table
LID_THICKNESS = 0.008
KNOB_HEIGHT = 0.03
APPROACH_RADIUS = 0.05
COVER_TOL = 0.015  # lid axis within this of the pot's axis
LIFT_HEIGHT = 0.03
# EE 5 mm above the knob's middle: the fingertips (1.4 cm beyond the EE) clear the disc.
GRASP = PickPlaceParams(grasp_dz=0.005, hover=0.10, close_time=0.7)


def center() -> tuple[float, float]:
    """The middle of the shared workspace (world xy); read lazily because ``sim.scene`` imports this package."""
    return float(np.mean(scene.WORKSPACE.x)), float(np.mean(scene.WORKSPACE.y))


def knob_world(view: "SimView") -> np.ndarray:
    return view.data.site("lid/knob").xpos.copy()


def rim_center(view: "SimView") -> np.ndarray:
    return view.body_pos("pot") + view.body_rot("pot")[:, 2] * POT.height


@register
class PotLidCovering(Task):
    name = "pot_lid_covering"
    title = "Pot Lid Covering"
    category = "rigid"
    description = "Pick up pot lid and place on pot"
    steps = (
        RubricStep("approach", 2.0, "approach"),
        RubricStep("pick_up_lid", 3.0, "pick up lid"),
        RubricStep("cover", 4.0, "cover"),
        RubricStep("return", 1.0, "return"),
    )
    max_steps = 600

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        side = float(rng.choice([-1.0, 1.0]))  # which side of the pot the lid lies on
        cx, cy = center()
        pot = [cx + rng.uniform(-0.04, 0.04), cy - side * rng.uniform(0.0, 0.06)]
        lid = [cx + rng.uniform(-0.05, 0.05), pot[1] + side * rng.uniform(0.22, 0.26)]
        return Layout(
            seed,
            {
                "side": side,
                "pot": np.round(pot, 4).tolist(),
                "pot_yaw": round(float(rng.uniform(0, np.pi)), 4),
                "lid": np.round(lid, 4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        px, py = layout.params["pot"]
        yaw = layout.params["pot_yaw"]
        pot = add_vessel(
            spec.worldbody,
            "pot",
            [px, py, z],
            POT,
            "grey",
            mass=1.2,
            quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
            inner_rgba=(0.3, 0.3, 0.32, 1.0),
        )
        # Two side handles, part of the pot's body (a fixed child frame), for looks and a realistic outline.
        for sign in (1, -1):
            add_box(
                pot,
                f"pot/handle{'ab'[sign < 0]}",
                [sign * (POT.radius + 0.015), 0, POT.height - 0.015],
                [0.018, 0.03, 0.006],
                "black",
                free=False,
            )
        lx, ly = layout.params["lid"]
        add_lid(
            spec.worldbody,
            "lid",
            [lx, ly, z + LID_LIP],
            LID_RADIUS,
            POT.inner_radius - 0.004,
            "grey",
            thickness=LID_THICKNESS,
            knob_height=KNOB_HEIGHT,
            lip_depth=LID_LIP,
        )

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Pick up the pot lid and put it on the pot.",
            steps=(
                "Move a gripper to the lid's knob.",
                "Grasp the knob and lift the lid.",
                "Place the lid on the pot so that it covers it.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Cover the pot with its lid.",
                "Take the lid by its handle and close the pot with it.",
                "Put the lid back on the pot.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        knob = knob_world(view)
        if any(predicates.ee_near(view, arm, knob, APPROACH_RADIUS) for arm in view.robot.arms):
            done.add("approach")
        held = predicates.held_by(view, "lid")
        lid = view.body_pos("lid")
        if held is not None and float(lid[2]) > z + LID_LIP + LIFT_HEIGHT and not view.in_contact("lid", "pot"):
            done.add("pick_up_lid")
        rim = rim_center(view)
        level = view.body_rot("lid")[2, 2] > np.cos(np.deg2rad(8.0))
        if (
            held is None
            and level
            and np.linalg.norm(lid[:2] - rim[:2]) < COVER_TOL
            and abs(float(lid[2] - rim[2])) < 0.008
            and view.in_contact("lid", "pot")
        ):
            done.add("cover")
        if {"approach", "pick_up_lid", "cover"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), ["lid", "pot"]
        ):
            done.add("return")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            knob_b = view.to_base(knob_world(view))
            rim_b = view.to_base(rim_center(view))
            arm, _ = best_arm(frames, [knob_b, rim_b])
            rot = top_down_rot(frames[arm].yaw_at(knob_b))
            carry = carry_target(arm, body_origin("lid"), rim_center, offset=(0.0, 0.0, 0.005))
            above = carry_target(arm, body_origin("lid"), rim_center, offset=(0.0, 0.0, 0.06))
            segments = [
                *pick(lambda v: v.to_base(knob_world(v)), rot, GRASP),
                Move(above, top_down_rot(frames[arm].yaw_at(rim_b)), speed=0.25),
                Move(carry, None, speed=0.08, tol=0.006),
                Grip(OPEN, 0.5),
                Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
            ]
            return [(arm, segments), home_both()]

        return PlannedExpert(plan)
