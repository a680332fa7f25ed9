"""Switch Pressing: move an arm to the light switch on the table and press it.

The switch is a spring-returned rocker (hinge joint with a preloaded spring and stops); it counts as
pressed once the hinge has turned past :data:`PRESSED` of its throw. Rubric (report appendix):
Move to position (3), press switch (4), retract (3).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.primitives import (
    CLOSED,
    Grip,
    Move,
    PlannedExpert,
    Ready,
    arm_frames,
    base_point,
    best_arm,
    grasp_yaw,
    home_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

SWITCH = objects.RockerSwitch()
SWITCH_COLORS = ("red", "orange", "yellow", "green")
PRESSED = 0.7  # fraction of the throw past which the switch is on
NEAR_XY = 0.03  # EE within this of the press point (horizontally) ...
NEAR_Z = 0.07  # ... and at most this far above it: "at the switch"
FINGERTIP = 0.014  # fingertips below the EE site when pointing down (measured on the ViperX meshes) [m]
PUSH = 0.006  # how far past flat the expert aims the fingertips: the paddle stops it at its limit


def press_point_world(layout: Layout, along: float = 0.8) -> np.ndarray:
    """(3,) world position of the paddle's top surface where it is pressed."""
    x, y = layout.params["switch"]
    yaw = layout.params["switch_yaw"]
    c, s = np.cos(yaw), np.sin(yaw)
    p = SWITCH.press_point(along)
    return np.array([x + c * p[0] - s * p[1], y + s * p[0] + c * p[1], scene.TABLE_HEIGHT + p[2]])


@register
class SwitchPressing(Task):
    name = "switch_pressing"
    title = "Switch Pressing"
    category = "semantic"
    description = "Move the arm to the light switch and press it"
    steps = (
        RubricStep("move", 3.0, "move to position"),
        RubricStep("press", 4.0, "press switch"),
        RubricStep("retract", 3.0, "retract"),
    )
    max_steps = 450

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        xy = ws.sample(rng, margin=0.06)
        return Layout(
            seed,
            {
                "switch": xy.round(4).tolist(),
                "switch_yaw": round(float(rng.uniform(-np.pi, np.pi)), 4),
                "color": str(rng.choice(SWITCH_COLORS)),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        x, y = layout.params["switch"]
        objects.add_rocker_switch(
            spec.worldbody,
            "switch",
            [x, y, scene.TABLE_HEIGHT],
            layout.params["color"],
            shape=SWITCH,
            yaw=layout.params["switch_yaw"],
        )

    def instruction(self, layout: Layout) -> Instruction:
        c = layout.params["color"]
        return Instruction(
            goal=f"Press the {c} light switch.",
            steps=(
                f"Move the gripper over the {c} switch.",
                "Press the switch down.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Turn on the {c} switch by pressing it.",
                f"Reach the {c} light switch and push it down.",
                "Flip the light switch on the table.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        done = set()
        target = press_point_world(layout)
        for arm in view.robot.arms:
            pos, _ = view.ee_pose(arm)
            d = np.asarray(pos) - target
            if np.linalg.norm(d[:2]) < NEAR_XY and -0.01 < d[2] < NEAR_Z:
                done.add("move")
        if view.joint_pos("switch/toggle") < -PRESSED * SWITCH.throw:
            done.add("press")
        if {"move", "press"} <= (scored | done) and predicates.arms_home(view, predicates.home_ee_base(view)):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        yaw = layout.params["switch_yaw"]
        press = press_point_world(layout)
        flat = scene.TABLE_HEIGHT + SWITCH.flat_top()

        def plan(view: "SimView"):
            frames = arm_frames(view)
            above = base_point(view, press + [0.0, 0.0, FINGERTIP + 0.04])
            down = base_point(view, [press[0], press[1], flat + FINGERTIP - PUSH])
            arm, _ = best_arm(frames, [above])
            # Fingers close across the paddle's length, so the closed fingertips' thin edge lands on its raised end.
            grip_yaw = grasp_yaw(yaw - view.base_yaw(), frames[arm].yaw_at(above), np.pi)
            rot = top_down_rot(grip_yaw)
            press_steps = [
                Ready(gripper=CLOSED),
                Move(above, rot, gripper=CLOSED, speed=0.4),
                Move(down, rot, speed=0.08, tol=0.004, timeout=0.8),
                Grip(CLOSED, 0.3),
                Move(above, rot, speed=0.2),
            ]
            return with_retreats([{arm: press_steps}, home_both()])

        return PlannedExpert(plan)
