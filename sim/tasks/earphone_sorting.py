"""Earphone Sorting (mobile): find the earphones among clutter on a side table and put them in a basket.

Rubric (report appendix): identify (2), pick up (3), place (4), retract (1).

The clutter sits on a table to the robot's left, outside the head camera's view at the start and
out of the arms' reach; the basket stands on a second table ahead, also out of reach. "Identify"
is the head camera turned (by the head, the base or both) so that the earphones project within
``IDENTIFY_EXTENT`` of the image centre. "Pick up" is the earphones held and lifted, "place" them
released inside the basket, "retract" all of that plus both arms back at rest and empty.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_offset
from sim.tasks.mobile_primitives import Arms, Deferred, Drive, Look, Together, WholeBodyExpert, base_pose2, in_view
from sim.tasks.placement import scatter
from sim.tasks.primitives import (
    OPEN,
    Grip,
    Home,
    Move,
    PickPlaceParams,
    arm_frames,
    best_arm,
    body_yaw_base,
    grasp_yaw,
    pick,
    top_down_rot,
)

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

SIDE_TABLE_SIZE = (0.6, 0.5)  # (x, y)
FRONT_TABLE_SIZE = (0.5, 0.8)
CASE_HALF = (0.03, 0.02, 0.014)  # the earphones' charging case: grasped across its 4 cm width
BASKET_INNER = (0.08, 0.08)
BASKET_WALL = 0.06
IDENTIFY_EXTENT = 0.25  # normalised image units from the centre (1 = the border)
LIFT_HEIGHT = 0.03
GRASP = PickPlaceParams(grasp_dz=0.012, hover=0.10, close_time=0.6)
STANDOFF = 0.35  # base centre to a table's near edge: the chassis front (0.30) plus a gap
DISTRACTORS = (
    ("block", "red"),
    ("can", "blue"),
    ("phone", "black"),
    ("marker", "yellow"),
    ("cube", "green"),
)


def add_earphones(parent, name: str, pos, yaw: float) -> None:
    """A white charging case with the two earbuds' stems showing on top (visual only)."""
    body = objects.add_box(parent, name, pos, CASE_HALF, "white", yaw=yaw, mass=0.04)
    for k, dy in enumerate((-0.009, 0.009)):
        bud = body.add_geom(
            name=f"{name}/bud{k}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.004, 0.006, 0],
            pos=[0.012, dy, CASE_HALF[2] + 0.003],
            rgba=[0.98, 0.98, 0.98, 1.0],
        )
        bud.contype = 0
        bud.conaffinity = 0
        bud.mass = 0.0


def add_distractor(parent, kind: str, name: str, xy, z: float, yaw: float, rgba: str) -> None:
    if kind == "block":
        objects.add_box(parent, name, [xy[0], xy[1], z + 0.02], [0.02, 0.02, 0.02], rgba, yaw=yaw, mass=0.05)
    elif kind == "can":
        objects.add_cylinder(parent, name, [xy[0], xy[1], z + 0.05], 0.025, 0.05, rgba, mass=0.08)
    elif kind == "phone":
        objects.add_box(parent, name, [xy[0], xy[1], z + 0.005], [0.04, 0.075, 0.005], rgba, yaw=yaw, mass=0.1)
    elif kind == "marker":
        objects.add_capsule(parent, name, [xy[0], xy[1], z + 0.01], 0.01, 0.05, rgba, yaw=yaw, mass=0.02)
    else:
        objects.add_box(parent, name, [xy[0], xy[1], z + 0.015], [0.015, 0.015, 0.015], rgba, yaw=yaw, mass=0.03)


@register
class EarphoneSorting(Task):
    name = "earphone_sorting"
    title = "Earphone Sorting"
    category = "semantic"
    description = "Find earphones in clutter, place in basket"
    robots = ("mobile_aloha",)
    steps = (
        RubricStep("identify", 2.0, "identify"),
        RubricStep("pick_up", 3.0, "pick up"),
        RubricStep("place", 4.0, "place"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 1500

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        # Both tables' nearest usable spots are > 0.85 m from the arms' mounts at the start: beyond the
        # ViperX's full stretch (see ``test_tasks_vessels_and_mobile``).
        side = [float(rng.uniform(0.0, 0.2)), float(rng.uniform(1.28, 1.35))]
        near_y = side[1] - SIDE_TABLE_SIZE[1] / 2
        ear = [side[0] + float(rng.uniform(-0.1, 0.1)), near_y + float(rng.uniform(0.08, 0.13))]
        clutter = scatter(
            rng,
            len(DISTRACTORS),
            [side[0] - 0.25, near_y + 0.06],
            [side[0] + 0.25, near_y + 0.3],
            min_dist=0.11,
            avoid=[ear],
        )
        front = [float(rng.uniform(1.15, 1.25)), float(rng.uniform(-0.15, 0.15))]
        basket = [front[0] - FRONT_TABLE_SIZE[0] / 2 + 0.13, front[1] + float(rng.uniform(-0.2, 0.2))]
        return Layout(
            seed,
            {
                "side_table": np.round(side, 4).tolist(),
                "front_table": np.round(front, 4).tolist(),
                "earphones": np.round(ear, 4).tolist(),
                "earphones_yaw": round(float(rng.uniform(-np.pi / 3, np.pi / 3)), 4),
                "clutter": {f"{k}_{c}": np.round(p, 4).tolist() for (k, c), p in zip(DISTRACTORS, clutter)},
                "clutter_yaw": np.round(rng.uniform(-np.pi, np.pi, len(DISTRACTORS)), 4).tolist(),
                "basket": np.round(basket, 4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        z = scene.TABLE_HEIGHT
        p = layout.params
        scene.add_table(spec, center=tuple(p["side_table"]), size=SIDE_TABLE_SIZE, name="side_table")
        scene.add_table(spec, center=tuple(p["front_table"]), size=FRONT_TABLE_SIZE, name="front_table")
        ex, ey = p["earphones"]
        add_earphones(spec.worldbody, "earphones", [ex, ey, z + CASE_HALF[2]], p["earphones_yaw"])
        for ((kind, rgba), name), yaw in zip(zip(DISTRACTORS, p["clutter"]), p["clutter_yaw"]):
            add_distractor(spec.worldbody, kind, name, p["clutter"][name], z, yaw, rgba)
        bx, by = p["basket"]
        objects.add_tray(spec.worldbody, "basket", [bx, by, z], BASKET_INNER, "brown", wall_height=BASKET_WALL)

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Find the earphones among the clutter and put them in the basket.",
            steps=(
                "Look around for the earphones.",
                "Go to the earphones and pick them up.",
                "Bring the earphones to the basket and put them in.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Locate the white earphone case in the mess and drop it into the basket.",
                "Pick the earphones out of the clutter and place them in the basket.",
                "Search the side table for the earphones, then sort them into the basket.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        ear = view.body_pos("earphones")
        if in_view(view, "head", ear, IDENTIFY_EXTENT):
            done.add("identify")
        if predicates.lifted(view, "earphones", z + CASE_HALF[2], LIFT_HEIGHT):
            done.add("pick_up")
        bx, by = layout.params["basket"]
        if predicates.placed_in(view, "earphones", [bx, by, z], BASKET_INNER, max_height=BASKET_WALL):
            done.add("place")
        if {"identify", "pick_up", "place"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), ["earphones"]
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> WholeBodyExpert:
        p = layout.params
        ex = p["earphones"][0]
        side_near = p["side_table"][1] - SIDE_TABLE_SIZE[1] / 2
        front_near = p["front_table"][0] - FRONT_TABLE_SIZE[0] / 2
        bx, by = p["basket"]
        left_turn = np.pi / 2
        # Face the side table with the earphones ahead of the right arm (base +x is world +y there,
        # base -y is world +x), then back off before turning so the chassis clears the table.
        at_side = (ex - 0.2, side_near - STANDOFF, left_turn)
        backed = (ex - 0.2, side_near - STANDOFF - 0.15, left_turn)
        turned = (ex - 0.2, side_near - STANDOFF - 0.15, 0.0)
        at_basket = (front_near - STANDOFF, by + 0.2, 0.0)

        def ear_world(view: "SimView") -> np.ndarray:
            return view.body_pos("earphones")

        def plan(view: "SimView"):
            frames = arm_frames(view)

            def pick_stage(v: "SimView") -> Arms:
                ear_b = v.to_base(ear_world(v))
                arm, _ = best_arm(frames, [ear_b])
                ref = frames[arm].yaw_at(ear_b)

                def rot(vv: "SimView") -> np.ndarray:
                    return top_down_rot(grasp_yaw(body_yaw_base(vv, "earphones") + np.pi / 2, ref, np.pi))

                state["arm"] = arm
                return Arms(
                    {
                        arm: [
                            Move(
                                lambda vv: vv.to_base(ear_world(vv)) + [0.0, 0.0, 0.18],
                                rot,
                                gripper=OPEN,
                                speed=0.3,
                                angular_speed=1.2,
                            ),
                            *pick(lambda vv: vv.to_base(ear_world(vv)), rot, GRASP),
                            Move(lambda vv: vv.to_base(ear_world(vv)) + [0.0, 0.0, 0.15], None, speed=0.2),
                        ]
                    }
                )

            def place_stage(v: "SimView") -> Arms:
                arm = state["arm"]

                def over(dz: float):
                    return carry_target(
                        arm,
                        body_origin("earphones"),
                        lambda vv: np.array([bx, by, scene.TABLE_HEIGHT]),
                        offset=(0.0, 0.0, dz),
                    )

                return Arms(
                    {
                        arm: [
                            Move(over(BASKET_WALL + 0.08), None, speed=0.25),
                            Move(over(CASE_HALF[2] + 0.03), None, speed=0.12),
                            Grip(OPEN, 0.5),
                            Move(ee_offset(arm, (0.0, 0.0, 0.1)), None, speed=0.2),
                        ]
                    }
                )

            state: dict[str, str] = {}
            return [
                Look(at=ear_world, rate=1.2, tol=0.05, timeout=4.0),
                # Turn on the spot towards the side table while the head looks ahead again.
                Together([Drive(lambda v: (*base_pose2(v)[:2], left_turn)), Look(angles=(0.0, 0.0))]),
                Drive(at_side),
                Deferred(pick_stage),
                Drive(backed),
                Drive(turned),
                Drive(at_basket),
                Deferred(place_stage),
                Arms({arm: [Home(gripper=1.0)] for arm in ("left", "right")}),
            ]

        return WholeBodyExpert(plan)
