"""Ring Stacking: pick up a ring lying on the table and drop it over a vertical pole.

The ring is a square collar of four upright walls (one rigid body): a parallel gripper's flat pads
jam against a round ring's curve, and a thin torus lying on the table is too low to pinch below its
middle, so the fingers would squeeze it out downwards. Rubric (report
appendix): Grasp ring (3), move to pole (3), stack (3), retract (1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target
from sim.tasks.placement import scatter
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    arm_frames,
    base_point,
    best_arm,
    body_yaw_base,
    grasp_yaw,
    home_both,
    pick,
    ready_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

RING_RADIUS = 0.06  # to the corners of the square's centre line
RING_WALL = 0.006  # half thickness of a wall
RING_HALF_HEIGHT = 0.012
RING_SIDES = 4
APOTHEM = RING_RADIUS * np.cos(np.pi / RING_SIDES)  # ring centre to the middle of a side
HOLE = APOTHEM - RING_WALL  # clear half width of the hole
POLE_RADIUS = 0.012
POLE_HEIGHT = 0.08
POLE_BASE_RADIUS = 0.05  # wider than the hole: a stacked ring rests on the base
POLE_BASE_HEIGHT = 0.01
RING_COLORS = ("red", "blue", "green", "orange", "purple")
LIFT = 0.03
# Fingertips ~9 mm above the table: as low as the IK's table clearance lets them, over most of the wall.
GRASP = PickPlaceParams(grasp_dz=0.011, hover=0.08)


def pole_top() -> float:
    """World height of the pole's tip."""
    return scene.TABLE_HEIGHT + POLE_BASE_HEIGHT + POLE_HEIGHT


@register
class RingStacking(Task):
    name = "ring_stacking"
    title = "Ring Stacking"
    category = "rigid"
    description = "Place a ring object onto a vertical pole"
    steps = (
        RubricStep("grasp", 3.0, "grasp ring"),
        RubricStep("move", 3.0, "move to pole"),
        RubricStep("stack", 3.0, "stack"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 600

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        # The pole stands mid-table so that the arm on the ring's side reaches both.
        pole = np.array([rng.uniform(ws.x[0] + 0.08, ws.x[1] - 0.05), rng.uniform(-0.06, 0.06)])
        # The ring lies on one side (either), clear of the pole's base.
        ys = (0.1, 0.2) if rng.random() < 0.5 else (-0.2, -0.1)
        ring = scatter(
            rng,
            1,
            [ws.x[0] + 0.03, ys[0]],
            [ws.x[1] - 0.03, ys[1]],
            min_dist=RING_RADIUS + POLE_BASE_RADIUS + 0.03,
            avoid=[pole],
        )[0]
        return Layout(
            seed,
            {
                "pole": pole.round(4).tolist(),
                "ring": ring.round(4).tolist(),
                "ring_yaw": round(float(rng.uniform(-np.pi / 4, np.pi / 4)), 4),
                "color": str(rng.choice(RING_COLORS)),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        px, py = layout.params["pole"]
        objects.add_pole(
            spec.worldbody,
            "pole",
            [px, py, z],
            POLE_RADIUS,
            POLE_HEIGHT,
            "grey",
            base_radius=POLE_BASE_RADIUS,
            base_height=POLE_BASE_HEIGHT,
        )
        rx, ry = layout.params["ring"]
        objects.add_ring(
            spec.worldbody,
            "ring",
            [rx, ry, z + RING_HALF_HEIGHT],
            RING_RADIUS,
            RING_WALL,
            layout.params["color"],
            segments=RING_SIDES,
            height=2 * RING_HALF_HEIGHT,
            yaw=layout.params["ring_yaw"],
            mass=0.04,
        )

    def instruction(self, layout: Layout) -> Instruction:
        c = layout.params["color"]
        return Instruction(
            goal=f"Put the {c} ring onto the pole.",
            steps=(
                f"Grasp the {c} ring.",
                "Move the ring above the pole.",
                "Lower the ring over the pole and let go.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Stack the {c} ring on the vertical pole.",
                f"Slide the {c} ring down over the pole.",
                f"Pick up the {c} ring and drop it around the pole.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        done = set()
        z = scene.TABLE_HEIGHT
        ring = view.body_pos("ring")
        held = predicates.held_by(view, "ring") is not None
        off_axis = float(np.linalg.norm(ring[:2] - np.asarray(layout.params["pole"])))
        if predicates.lifted(view, "ring", z + RING_HALF_HEIGHT, LIFT):
            done.add("grasp")
        if held and off_axis < 0.025:
            done.add("move")
        # Around the pole: its axis inside the hole, the ring below the pole's top and let go.
        if not held and off_axis < HOLE - POLE_RADIUS and ring[2] < pole_top() - 0.02:
            done.add("stack")
        if {"grasp", "move", "stack"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), ["ring"]
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT
        pole_w = np.array([*layout.params["pole"], 0.0])
        top = pole_top()

        def plan(view: "SimView"):
            frames = arm_frames(view)
            ring_w = view.body_pos("ring")
            pole = base_point(view, [pole_w[0], pole_w[1], top])
            arm, _ = best_arm(frames, [base_point(view, ring_w), pole])
            frame = frames[arm]
            grip_b, yaw = _grip_side(view, frame, ring_w)

            def tip(v: "SimView") -> np.ndarray:
                return np.array([pole_w[0], pole_w[1], top])

            above_pole = carry_target(arm, body_origin("ring"), tip, offset=(0.0, 0.0, 0.05))
            around_pole = carry_target(arm, body_origin("ring"), tip, offset=(0.0, 0.0, -0.035))
            segments = [
                *pick(grip_b, top_down_rot(yaw), GRASP),
                Move(lambda v: np.asarray(v.ee_pose_base(arm)[0]) + [0.0, 0.0, top - z + 0.03], None, speed=0.3),
                Move(above_pole, None, speed=0.3),
                Move(around_pole, None, speed=0.15, tol=0.008),
                Grip(OPEN, 0.4),
                Move(lambda v: np.asarray(v.ee_pose_base(arm)[0]) + [0.0, 0.0, 0.08], None, speed=0.25),
            ]
            return with_retreats([ready_both(), {arm: segments}, home_both()])

        return PlannedExpert(plan)


def _grip_side(view: "SimView", frame: ArmFrame, ring_world: np.ndarray) -> tuple[np.ndarray, float]:
    """The middle of the ring side to pinch (base frame, at the ring's height) and the finger yaw.

    The fingers close along a side's outward normal; of the four sides, the nearest to the arm's mount
    (the ring then hangs away from the arm), with the wrist's twist from its untwisted yaw as tie-break.
    """
    ring_b = base_point(view, ring_world)
    ring_yaw = body_yaw_base(view, "ring")
    options = []
    for k in range(RING_SIDES):
        normal = ring_yaw + np.pi / RING_SIDES + k * 2 * np.pi / RING_SIDES  # add_ring's piece centres
        point = ring_b + APOTHEM * np.array([np.cos(normal), np.sin(normal), 0.0])
        yaw = grasp_yaw(normal, frame.yaw_at(point), np.pi)  # the two fingers are interchangeable
        options.append((frame.reach(point) + 0.05 * abs(yaw - frame.yaw_at(point)), point, yaw))
    _, point, yaw = min(options, key=lambda o: o[0])
    return point, float(yaw)
