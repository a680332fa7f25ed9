"""Sequential Button Press (mobile): press three buttons on a tall console in the instructed order.

Rubric (report appendix): 3 pts per correct press, 3 buttons, retract (1).

The console stands well beyond the arms' reach from the robot's start and its top is higher than
a top-down press reaches with the lift at its lowest, so the base must drive up to it and the lift
must rise. Press ``k`` scores when the ``k``-th button of the instructed order is held down (alone)
after presses ``1..k-1`` have scored; pressing out of order scores nothing but can be recovered by
pressing the right button next. "Retract" is every press scored and both arms back at rest and empty.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.mobile_primitives import (
    Arms,
    Deferred,
    Drive,
    Lift,
    Look,
    Together,
    WholeBodyExpert,
    standoff_pose,
)
from sim.tasks.primitives import CLOSED, Home, Move, arm_frames, best_arm, in_turns, pitched_rot

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

COLORS = ("red", "green", "blue")
CONSOLE_HALF = (0.15, 0.27)  # (depth, width) half extents of the console's top
BUTTON_SPACING = 0.12
BUTTON_SETBACK = 0.04  # from the console's near edge to the button row, minus the depth half
CAP_HEIGHT = 0.03  # tall caps keep the fingers clear of the (avoided) housing when pressed
CAP_RADIUS = 0.018
HOUSING_HALF = (0.035, 0.035, 0.01)
TRAVEL = 0.008
PRESSED = 0.005  # slide displacement [m] that counts as pressed
# Base centre to the console's near face when pressing: the chassis front (0.30) plus a gap.
STANDOFF = 0.35
PRESS_LIFT = 0.35  # the lift's top: a top-down press needs it (see ``test_tasks_vessels_and_mobile``)
TUCK = np.array([0.0, 0.0, 0.06])  # base frame, from the rest pose: fingers well above the caps


def button_top(layout: Layout, color: str) -> np.ndarray:
    """World position of a button's cap top at rest."""
    return np.asarray(layout.params["buttons"][color], dtype=float) + [0.0, 0.0, 2 * HOUSING_HALF[2] + CAP_HEIGHT]


def pressed(view: "SimView", color: str) -> bool:
    return view.joint_pos(f"button_{color}/press") < -PRESSED


@register
class SeqButtonPress(Task):
    name = "seq_button_press"
    title = "Seq. Button Press"
    category = "semantic"
    description = "Press 3 buttons in instructed order"
    robots = ("mobile_aloha",)
    steps = (
        RubricStep("press_1", 3.0, "correct press: first button of the instructed order"),
        RubricStep("press_2", 3.0, "correct press: second button of the instructed order"),
        RubricStep("press_3", 3.0, "correct press: third button of the instructed order"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 1200

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        # The console's near edge 1.25-1.4 m ahead of the start (the arms reach ~0.8 m at most).
        yaw = float(rng.uniform(-0.35, 0.35))
        near = np.array([rng.uniform(1.25, 1.4), rng.uniform(-0.3, 0.3)])
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        left = np.array([-np.sin(yaw), np.cos(yaw)])
        centre = near + fwd * CONSOLE_HALF[0]
        height = float(rng.uniform(1.30, 1.36))
        row = near + fwd * (CONSOLE_HALF[0] - BUTTON_SETBACK)
        slots = rng.permutation(3)  # which colour sits at which of the three positions
        buttons = {
            c: [*(row + left * BUTTON_SPACING * (slots[i] - 1)).round(4).tolist(), round(height, 4)]
            for i, c in enumerate(COLORS)
        }
        order = [COLORS[i] for i in rng.permutation(3)]
        return Layout(
            seed,
            {
                "console": [*centre.round(4).tolist(), round(height, 4)],
                "console_yaw": round(yaw, 4),
                "buttons": buttons,
                "order": order,
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        cx, cy, h = layout.params["console"]
        yaw = layout.params["console_yaw"]
        # A solid cabinet (a fixture) with the buttons on its top.
        objects.add_box(
            spec.worldbody,
            "console",
            [cx, cy, h / 2],
            [CONSOLE_HALF[0], CONSOLE_HALF[1], h / 2],
            (0.3, 0.32, 0.36, 1.0),
            yaw=yaw,
            free=False,
            contact=objects.FIXTURE,
        )
        for c in COLORS:
            objects.add_button(
                spec.worldbody,
                f"button_{c}",
                layout.params["buttons"][c],
                c,
                cap_radius=CAP_RADIUS,
                cap_height=CAP_HEIGHT,
                travel=TRAVEL,
                housing_half=HOUSING_HALF,
                yaw=yaw,
            )
            # The cap rests on its welded housing, and MuJoCo does not filter contacts between a child and
            # a parent welded to the world: without this the housing holds the cap up (the joint limit
            # already bounds the travel).
            spec.add_exclude(bodyname1=f"button_{c}", bodyname2=f"button_{c}/cap")

    def instruction(self, layout: Layout) -> Instruction:
        a, b, c = layout.params["order"]
        return Instruction(
            goal=f"Press the {a} button, then the {b} button, then the {c} button.",
            steps=(
                "Drive up to the console and raise the arms above it.",
                f"Press the {a} button.",
                f"Press the {b} button.",
                f"Press the {c} button.",
                "Lower the arms and return them to their rest pose.",
            ),
            paraphrases=(
                f"Push the buttons in this order: {a}, {b}, {c}.",
                f"Go to the console and press {a}, {b} and then {c}.",
                f"First press {a}, next {b}, and finally {c}.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        order = layout.params["order"]
        down = {c: pressed(view, c) for c in COLORS}
        done: set[str] = set()
        for k, color in enumerate(order):
            key = f"press_{k + 1}"
            previous_ok = k == 0 or f"press_{k}" in scored
            alone = down[color] and not any(down[o] for o in COLORS if o != color)
            if previous_ok and alone:
                done.add(key)
        if {"press_1", "press_2", "press_3"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), []
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> WholeBodyExpert:
        cx, cy, h = layout.params["console"]
        yaw = layout.params["console_yaw"]
        near = np.array([cx, cy]) - CONSOLE_HALF[0] * np.array([np.cos(yaw), np.sin(yaw)])
        goal = standoff_pose(near, yaw, STANDOFF)
        centre_top = np.array([cx, cy, h])

        def tucked(arm: str):
            # Pulled back and up from rest, so the grippers clear the console while the base drives up.
            return lambda view: np.asarray(view.ee_pose_base(arm)[0]) + TUCK

        def press_all(view: "SimView") -> Arms:
            frames = arm_frames(view)
            tuck = {arm: np.asarray(view.ee_pose_base(arm)[0]) for arm in frames}
            steps: list = []
            for color in layout.params["order"]:
                top_b = view.to_base(button_top(layout, color))
                arm, _ = best_arm(frames, [top_b])
                # Nearly straight down, turned towards the button from the arm's mount: an untwisted wrist.
                rot = pitched_rot(frames[arm].azimuth(top_b), np.deg2rad(80.0))
                steps.append(
                    (
                        arm,
                        [
                            # Turn the wrist first, where the arm is comfortable, then reach: a large turn on
                            # the way can lead the IK into a wrist limit.
                            Move(tuck[arm], rot, gripper=CLOSED, speed=0.3, angular_speed=1.5),
                            Move(top_b + [0.0, 0.0, 0.06], rot, speed=0.3),
                            # The fingertips sit 1.4 cm beyond the EE; push the cap 2 mm past its travel.
                            Move(top_b + [0.0, 0.0, 0.0137 - TRAVEL - 0.002], rot, speed=0.06, tol=0.004, timeout=1.0),
                            Move(top_b + [0.0, 0.0, 0.06], rot, speed=0.15),
                            Move(tuck[arm], None, speed=0.3),
                        ],
                    )
                )
            return Arms(in_turns(steps))

        return WholeBodyExpert(
            lambda view: [
                Arms({arm: [Move(tucked(arm), None, speed=0.3)] for arm in ("left", "right")}),
                Together([Drive(goal), Lift(PRESS_LIFT), Look(at=centre_top)]),
                Deferred(press_all),
                Drive(standoff_pose(near, yaw, STANDOFF + 0.3)),
                Together([Lift(0.0), Look(angles=(0.0, 0.0))]),
                Arms({arm: [Home(gripper=1.0)] for arm in ("left", "right")}),
            ]
        )
