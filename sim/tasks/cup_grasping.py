"""Cup Grasping: push a plate to the table's centre, set a cup lying on its side upright, put it on the plate.

Rubric (report appendix): push plate (3), upright cup (2), pick up (2), place (2), retract (1).

The cup starts lying on its side, mouth pointing away from the arm that will take it, so uprighting
is real. The expert uprights it *in the hand*: it grasps the cup top-down across its body, lifts it,
and turns the gripper to point horizontally, which swings the cup's axis to vertical. "Upright"
means the cup's axis is within ``UPRIGHT_TOL`` of vertical. As the report's "must first push plate
to center" says, the cup steps only count once the plate has been pushed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.rotations import axis_angle_to_matrix, matrix_to_quat
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_backward, ee_offset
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
    grasp_yaw,
    home_both,
    pick,
    top_down_rot,
)
from sim.tasks.vessels import VesselShape, add_plate, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.tasks.primitives import ArmContext
    from sim.view import SimView

CUP = VesselShape(radius=0.024, height=0.085, wall=0.004, floor=0.006, segments=12)
PLATE_RADIUS = 0.08
PLATE_TOP = 0.018  # disc thickness: where a cup's floor rests, above the table
PLATE_TOL = 0.025  # plate centre within this of the table centre counts as pushed there
UPRIGHT_TOL = np.deg2rad(20.0)
LIFT_HEIGHT = 0.03
# The EE (1.4 cm short of the fingertips) closes just above the lying cup's axis: its widest part.
GRASP = PickPlaceParams(grasp_dz=0.004, hover=0.10, close_time=0.7)
PUSH_Z = 0.026  # EE height above the table while pushing: fingertips 1.2 cm up, below the plate's rim
PUSH_CONTACT = 0.010  # from the EE axis to the fingertips' pushing face (measured: the tips taper)


def center() -> tuple[float, float]:
    """The middle of the shared workspace (world xy); read lazily because ``sim.scene`` imports this package."""
    return float(np.mean(scene.WORKSPACE.x)), float(np.mean(scene.WORKSPACE.y))


def cup_axis(view: "SimView") -> np.ndarray:
    return view.body_rot("cup")[:, 2]  # (3,) world, floor -> rim


def cup_upright(view: "SimView", tol: float = UPRIGHT_TOL) -> bool:
    return float(np.arccos(np.clip(cup_axis(view)[2], -1.0, 1.0))) < tol


def cup_center_world(view: "SimView") -> np.ndarray:
    return view.body_pos("cup") + cup_axis(view) * CUP.height / 2


@register
class CupGrasping(Task):
    name = "cup_grasping"
    title = "Cup Grasping"
    category = "rigid"
    description = "Place a cup onto a plate; must first push plate to center"
    steps = (
        RubricStep("push_plate", 3.0, "push plate"),
        RubricStep("upright", 2.0, "upright cup"),
        RubricStep("pick_up", 2.0, "pick up"),
        RubricStep("place", 2.0, "place"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 900

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        # side +1: plate on the left, cup on the right (taken by the right arm); -1 mirrors it.
        side = float(rng.choice([-1.0, 1.0]))
        cx, cy = center()
        plate = [cx + rng.uniform(-0.04, 0.04), cy + side * rng.uniform(0.14, 0.19)]
        cup = [cx + rng.uniform(-0.05, 0.05), cy - side * rng.uniform(0.17, 0.21)]
        # Mouth direction: between the static arms' and the mobile arms' forward directions.
        mouth_yaw = -side * rng.uniform(np.deg2rad(10.0), np.deg2rad(80.0))
        return Layout(
            seed,
            {
                "side": side,
                "plate": np.round(plate, 4).tolist(),
                "cup": np.round(cup, 4).tolist(),
                "mouth_yaw": round(float(mouth_yaw), 4),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        px, py = layout.params["plate"]
        add_plate(spec.worldbody, "plate", [px, py, z], PLATE_RADIUS, "white", thickness=PLATE_TOP, rim=0.008)
        yaw = layout.params["mouth_yaw"]
        axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        # Body z (floor -> rim) laid along ``axis``: turn z onto x, then yaw. Its local +x wall faces down.
        rot = axis_angle_to_matrix([0, 0, 1], yaw) @ axis_angle_to_matrix([0, 1, 0], np.pi / 2)
        cx, cy = layout.params["cup"]
        floor_centre = np.array([cx, cy, z + CUP.radius]) - axis * CUP.height / 2
        add_vessel(
            spec.worldbody, "cup", floor_centre, CUP, "blue", quat=matrix_to_quat(rot), mass=0.04, inner_rgba="white"
        )

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Push the plate to the center of the table, then stand the cup up and place it on the plate.",
            steps=(
                "Push the plate to the center of the table.",
                "Pick up the cup and turn it upright.",
                "Lift the upright cup.",
                "Place the cup on the plate.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "First slide the plate to the middle of the table, then set the fallen cup upright on it.",
                "Center the plate, then put the cup on it standing up.",
                "Move the plate to the table's center and place the cup upright onto the plate.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        plate = view.body_pos("plate")
        plate_flat = view.body_rot("plate")[2, 2] > np.cos(np.deg2rad(10.0))
        if plate_flat and np.linalg.norm(plate[:2] - np.asarray(center())) < PLATE_TOL:
            done.add("push_plate")
        if "push_plate" not in scored | done:
            return done
        held = predicates.held_by(view, "cup")
        if cup_upright(view):
            done.add("upright")
            if held is not None and float(view.body_pos("cup")[2]) > z + LIFT_HEIGHT:
                done.add("pick_up")
        cup = view.body_pos("cup")
        on_plate = (
            held is None
            and cup_upright(view, np.deg2rad(15.0))
            and np.linalg.norm(cup[:2] - plate[:2]) < PLATE_RADIUS - CUP.radius
            and abs(float(cup[2]) - float(plate[2] + PLATE_TOP)) < 0.012
            and view.in_contact("cup", "plate")
        )
        if on_plate:
            done.add("place")
        if {"upright", "pick_up", "place"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), ["cup", "plate"]
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            pusher, picker = ("left", "right") if layout.params["side"] > 0 else ("right", "left")
            frames = arm_frames(view)
            return [
                (pusher, [PushTo(frames[pusher], "plate", center(), PLATE_RADIUS)]),
                (pusher, [Home()]),
                (picker, upright_and_place_segments(view, picker)),
                home_both(),
            ]

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


@dataclass
class PushTo(Segment):
    """Push the plate until its centre is within ``tol`` of ``target`` (world xy), re-aiming after each stroke.

    Each stroke: hover behind the plate (seen from the target), descend with closed fingers, slide
    through to where the plate should end, rise. A stroke that leaves the plate off target is
    followed by another along the remaining error, up to ``attempts`` strokes.
    """

    frame: ArmFrame
    body: str
    target: tuple[float, float]
    radius: float
    tol: float = 0.012
    attempts: int = 3
    speed: float = 0.08

    def start(self, ctx: "ArmContext") -> None:
        super().start(ctx)
        self._left = self.attempts
        self._moves: list[Move] = []
        self._plan_stroke(ctx)

    def _plan_stroke(self, ctx: "ArmContext") -> None:
        view = ctx.view
        z = scene.TABLE_HEIGHT
        p = view.body_pos(self.body)[:2]
        err = np.asarray(self.target) - p
        dist = float(np.linalg.norm(err))
        self._left -= 1
        if dist < self.tol or self._left < 0:
            self._moves = []
            return
        d = err / dist
        behind = p - d * (self.radius + PUSH_CONTACT + 0.02)
        end = np.asarray(self.target) - d * (self.radius + PUSH_CONTACT)

        def at(xy, h):
            return base_point(view, [xy[0], xy[1], z + h])

        # Fingers closing across the stroke, so their broad faces push; of the two such wrist yaws
        # the one nearer the untwisted wrist over the plate.
        d_base = at(end, 0.0) - at(behind, 0.0)
        across = float(np.arctan2(d_base[1], d_base[0])) + np.pi / 2
        self._rot = top_down_rot(grasp_yaw(across, self.frame.yaw_at(at(p, 0.0)), np.pi))

        self._moves = [
            Move(at(behind, 0.12), self._rot, gripper=CLOSED, speed=0.3),
            Move(at(behind, PUSH_Z), self._rot, speed=0.15),
            Move(at(end, PUSH_Z), self._rot, speed=self.speed, timeout=2.0),
            Move(at(end - d * 0.02, 0.12), self._rot, speed=0.2),
        ]
        self._moves[0].start(ctx)

    def tick(self, ctx: "ArmContext") -> bool:
        if not self._moves:
            return True
        if self._moves[0].tick(ctx):
            self._moves.pop(0)
            if self._moves:
                self._moves[0].start(ctx)
            else:
                self._plan_stroke(ctx)
        return not self._moves


def _radial(view: "SimView", arm: str, world_xy) -> np.ndarray:
    """Horizontal unit vector (base frame) from the arm's mount towards a world point."""
    mount = base_point(view, view.body_pos(view.robot.arms[arm].root_body))
    d = base_point(view, [world_xy[0], world_xy[1], scene.TABLE_HEIGHT]) - mount
    d[2] = 0.0
    return d / np.linalg.norm(d)


def lying_grasp_rot(view: "SimView", arm: str) -> np.ndarray:
    """Top-down grasp across the lying cup whose EE z axis points along the cup's axis.

    Fingers must close across the body (closing axis perpendicular to the cup's axis); of the two
    such closing directions, the one with EE z along floor -> rim makes the later turn to
    'gripper horizontal, EE z up' bring the cup upright rather than upside down.
    """
    _, axis = view.to_base(view.body_pos("cup"), view.body_rot("cup"))
    a = axis[:, 2]
    yaw = float(np.arctan2(a[1], a[0])) + np.pi / 2
    rot = top_down_rot(yaw)
    if rot[:, 2] @ a < 0:
        rot = top_down_rot(yaw + np.pi)
    return rot


def upright_rot(view: "SimView", arm: str, toward_xy) -> np.ndarray:
    """Gripper horizontal along the mount -> ``toward_xy`` direction with EE z up (base frame)."""
    x = _radial(view, arm, toward_xy)
    z = np.array([0.0, 0.0, 1.0])
    return np.column_stack([x, np.cross(z, x), z])


def plate_top(view: "SimView") -> np.ndarray:
    return view.body_pos("plate") + view.body_rot("plate")[:, 2] * PLATE_TOP


def upright_and_place_segments(view: "SimView", arm: str) -> list[Segment]:
    """Grasp the lying cup across its body, lift it, turn it upright in the hand, stand it on the plate."""
    z = scene.TABLE_HEIGHT

    def cup_grasp_point(v: "SimView") -> np.ndarray:
        return base_point(v, cup_center_world(v))

    def raised(v: "SimView") -> np.ndarray:
        ee, _ = v.ee_pose_base(arm)
        return np.array([ee[0], ee[1], base_point(v, [0.0, 0.0, z + 0.17])[2]])

    def rot_up(v: "SimView") -> np.ndarray:
        return upright_rot(v, arm, center())

    def grasp_rot(v: "SimView") -> np.ndarray:
        return lying_grasp_rot(v, arm)

    return [
        # Turn the wrist well above the cup first: a large reorientation near the table can swing the
        # fingers into the cup before the IK catches up.
        Move(lambda v: cup_grasp_point(v) + [0.0, 0.0, 0.18], grasp_rot, gripper=OPEN, speed=0.3, angular_speed=1.2),
        *pick(cup_grasp_point, grasp_rot, GRASP),
        Move(raised, None, speed=0.2),
        Move(raised, rot_up, speed=0.15, angular_speed=1.0, timeout=2.0),
        # The cup's floor (its body origin) over the plate's centre, then just above the plate.
        Move(carry_target(arm, body_origin("cup"), plate_top, (0.0, 0.0, 0.06)), rot_up, speed=0.25),
        Move(carry_target(arm, body_origin("cup"), plate_top, (0.0, 0.0, 0.006)), rot_up, speed=0.12),
        Grip(OPEN, 0.5),
        # Slide the open fingers back off the cup along the gripper's axis before rising; 6 cm clears
        # the fingertips past the cup's near side with a margin.
        Move(ee_backward(arm, 0.06), None, speed=0.15, tol=0.015, timeout=1.0),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]
