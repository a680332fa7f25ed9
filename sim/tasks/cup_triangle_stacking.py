"""Cup Triangle Stacking: turn three upright cups upside down and stack them into a triangle, two below, one on top.

Rubric (report appendix): per cup pick up (1) + position (1-3); top (3), retract (1). The
positions rise with the stack: the first bottom cup standing inverted on the mat (1), the second
inverted beside it (2), the third inverted on both (3, the report's "top").

The cups start upright on either side of the table. The expert takes each from the side with the
gripper level, lifts it, rolls the wrist half a turn (which turns the cup upside down in the hand)
and sets it down mouth first. A cup is "inverted" with its axis within ``INVERTED_TOL`` of straight
down; the second bottom cup must stand within ``SIDE_GAP`` of touching the first; the top cup must
rest on both bottom cups (touching each, not the table) over the middle of the pair.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.rotations import axis_angle_to_matrix
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_backward, ee_offset
from sim.tasks.primitives import (
    CLOSED,
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    home_both,
    pitched_rot,
    ready_both,
    with_retreats,
)
from sim.tasks.vessels import VesselShape, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

CUP = VesselShape(radius=0.026, height=0.09, wall=0.004, floor=0.006, segments=12)
CUP_COLORS = ("red", "green", "blue", "yellow", "orange", "purple")
ROLES = ("bottom_1", "bottom_2", "top")  # in the order the cups are stacked
GAP = 0.004  # between the bottom cups' walls when the expert sets them down
SPACING = 2 * CUP.radius + GAP  # between the bottom cups' axes
SIDE_GAP = 0.02  # the second bottom cup counts as beside the first up to this far from touching
MAT_HALF = (0.05, 0.08)  # where the triangle is built (a mat, visual only)
INVERTED_TOL = np.deg2rad(15.0)
LIFT = 0.03
TOP_TOL = 0.02  # the top cup's axis within this of the middle of the bottom pair
APPROACH_BACK = 0.05  # the open fingers line up this far behind a cup before closing in on it
RELEASE_BACK = 0.07  # after letting go, the fingers slide back this far (past the cup's far side)
LIFT_HEIGHT = 0.15  # where cups are turned over, above the table
ROWS = ((0.33, 0.37), (0.63, 0.67))  # x ranges where cups start: in front of the mat, behind it
# The wrist's roll joint spans one turn from stop to stop, rest in the middle, and turning a cup over
# takes half a turn: the grasp starts this far on the other side of level, so the turn ends the same
# margin short of the stop (the cup still ends plumb, as it was grasped tilted by the same amount).
ROLL_MARGIN = np.deg2rad(15.0)


def cup_axis(view: "SimView", cup: str) -> np.ndarray:
    return view.body_rot(cup)[:, 2]  # (3,) world, floor -> rim


def cup_centre(view: "SimView", cup: str) -> np.ndarray:
    return view.body_pos(cup) + cup_axis(view, cup) * CUP.height / 2  # (3,)


def inverted(view: "SimView", cup: str, tol: float = INVERTED_TOL) -> bool:
    return float(cup_axis(view, cup)[2]) < -np.cos(tol)


def standing_inverted(view: "SimView", cup: str) -> bool:
    """Upside down, let go of and resting on the table (its centre half a cup above it)."""
    z = scene.TABLE_HEIGHT
    return (
        inverted(view, cup)
        and predicates.held_by(view, cup) is None
        and abs(float(cup_centre(view, cup)[2]) - (z + CUP.height / 2)) < 0.01
        and view.in_contact(cup, "table")
    )


@register
class CupTriangleStacking(Task):
    name = "cup_triangle_stacking"
    title = "Cup Triangle Stacking"
    category = "long-horizon"
    description = "Invert 3 cups in triangle: 2 bottom, 1 top"
    robots = ("aloha",)
    steps = (
        RubricStep("pick_1", 1.0, "cup 1: pick up"),
        RubricStep("position_1", 1.0, "cup 1: position (inverted on the mat)"),
        RubricStep("pick_2", 1.0, "cup 2: pick up"),
        RubricStep("position_2", 2.0, "cup 2: position (inverted beside cup 1)"),
        RubricStep("pick_3", 1.0, "cup 3: pick up"),
        RubricStep("top", 3.0, "top (cup 3 inverted on both)"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 1400

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        colors = [str(c) for c in rng.choice(CUP_COLORS, size=3, replace=False)]
        mat = [0.5 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02)]
        # The first bottom cup starts on the right (its arm sets it down on the right of the pair), the
        # second on the left, the top one on either side. Cups start in a row in front of the mat or one
        # behind it, clear of the gripper's cross bar when it sets a cup down on the mat, and close enough
        # to the middle for a level grasp (near its mount an arm cannot hold the gripper level that low).
        top_side = float(rng.choice([-1.0, 1.0]))
        sides = {"bottom_1": -1.0, "bottom_2": 1.0, "top": top_side}
        starts: dict[str, list[float]] = {}
        for side in (-1.0, 1.0):
            mine = [r for r in ROLES if sides[r] == side]
            rows = rng.permutation(ROWS)[: len(mine)]
            for role, (x0, x1) in zip(mine, rows):
                starts[role] = [round(float(rng.uniform(x0, x1)), 4), round(float(side * rng.uniform(0.06, 0.12)), 4)]
        return Layout(
            seed,
            {
                "colors": dict(zip(ROLES, colors)),
                "cups": starts,
                "cup_yaw": {r: round(float(rng.uniform(0, 2 * np.pi / CUP.segments)), 4) for r in ROLES},
                "mat": np.round(mat, 4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        mx, my = layout.params["mat"]
        objects.add_patch(spec.worldbody, "mat", [mx, my, z], MAT_HALF, (0.8, 0.78, 0.7, 1.0))
        for role in ROLES:
            x, y = layout.params["cups"][role]
            yaw = layout.params["cup_yaw"][role]
            add_vessel(
                spec.worldbody,
                cup_name(layout, role),
                [x, y, z],
                CUP,
                layout.params["colors"][role],
                quat=objects.yaw_quat(yaw),
                mass=0.03,
                inner_rgba="white",
            )

    def instruction(self, layout: Layout) -> Instruction:
        c1, c2, c3 = (layout.params["colors"][r] for r in ROLES)
        return Instruction(
            goal=f"Turn the three cups upside down and stack them in a triangle on the mat: the {c1} and {c2} "
            f"cups side by side at the bottom, the {c3} cup on top.",
            steps=(
                f"Pick up the {c1} cup.",
                "Turn it upside down and set it on the mat.",
                f"Pick up the {c2} cup.",
                f"Turn it upside down and set it right beside the {c1} cup.",
                f"Pick up the {c3} cup.",
                f"Turn it upside down and rest it on top of the {c1} and {c2} cups.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Build an upside-down cup pyramid: {c1} and {c2} below, {c3} on top.",
                f"Invert the cups and stack them two on the bottom ({c1}, {c2}) and one on top ({c3}).",
                f"Make a triangle of inverted cups with the {c3} cup resting on the {c1} and {c2} cups.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        b1, b2, top = (cup_name(layout, r) for r in ROLES)
        done: set[str] = set()
        for k, cup in enumerate((b1, b2, top), start=1):
            if predicates.held_by(view, cup) is not None and cup_centre(view, cup)[2] > z + CUP.height / 2 + LIFT:
                done.add(f"pick_{k}")
        mat = [*layout.params["mat"], z]
        on_mat = {
            c: standing_inverted(view, c) and predicates.in_rect(cup_centre(view, c), mat, MAT_HALF) for c in (b1, b2)
        }
        if on_mat[b1]:
            done.add("position_1")
        apart = float(np.linalg.norm((cup_centre(view, b1) - cup_centre(view, b2))[:2]))
        if on_mat[b1] and on_mat[b2] and 2 * CUP.radius - 0.004 < apart < 2 * CUP.radius + SIDE_GAP:
            done.add("position_2")
        if on_mat[b1] and on_mat[b2] and resting_on_pair(view, top, b1, b2):
            done.add("top")
        others = {s.key for s in self.steps} - {"retract"}
        if others <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), [b1, b2, top]):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        b1, b2, top = (cup_name(layout, r) for r in ROLES)
        z = scene.TABLE_HEIGHT
        mx, my = layout.params["mat"]
        top_arm = "left" if layout.params["cups"]["top"][1] > 0 else "right"

        def first_spot(view: "SimView") -> np.ndarray:
            return np.array([mx, my - SPACING / 2, z + CUP.height])

        def beside_first(view: "SimView") -> np.ndarray:
            # Next to where the first cup actually stands, not where it was meant to.
            p = view.body_pos(b1)
            return np.array([p[0], p[1] + SPACING, z + CUP.height])

        def on_pair(view: "SimView") -> np.ndarray:
            return (view.body_pos(b1) + view.body_pos(b2)) / 2 + [0.0, 0.0, CUP.height]

        def plan(view: "SimView"):
            frames = arm_frames(view)
            return with_retreats(
                [
                    ready_both(),
                    {"right": cup_segments(frames["right"], b1, first_spot)},
                    {"left": cup_segments(frames["left"], b2, beside_first)},
                    {top_arm: cup_segments(frames[top_arm], top, on_pair)},
                    home_both(),
                ]
            )

        return PlannedExpert(plan)


def cup_name(layout: Layout, role: str) -> str:
    return f"cup_{layout.params['colors'][role]}"


def resting_on_pair(view: "SimView", top: str, b1: str, b2: str) -> bool:
    """``top`` upside down, let go of, touching both bottom cups and not the table, over their middle."""
    mid = (cup_centre(view, b1) + cup_centre(view, b2)) / 2
    c = cup_centre(view, top)
    return bool(
        inverted(view, top)
        and predicates.held_by(view, top) is None
        and view.in_contact(top, b1)
        and view.in_contact(top, b2)
        and not view.in_contact(top, "table")
        and np.linalg.norm((c - mid)[:2]) < TOP_TOL
        and abs(float(c[2] - mid[2]) - CUP.height) < 0.015
    )


# --- expert pieces -----------------------------------------------------------------------------------


def level_rot(azimuth: float, roll: float) -> np.ndarray:
    """The gripper level, pointing along ``azimuth``; ``roll = 0`` has its z axis up, ``pi`` down."""
    return pitched_rot(azimuth, 0.0, roll)


def upended_rot(arm: str, cup: str, azimuth: float):
    """Rotation callable: the EE turned so that the held cup's axis points straight down, facing ``azimuth``.

    Measured from the cup as it sits in the hand: the quarter turns leave it a little off (the wrist
    lags near its stop, and the cup may have turned in the fingers).
    """

    def fn(view: "SimView") -> np.ndarray:
        _, ee_rot = view.ee_pose_base(arm)
        _, cup_rot = view.to_base(view.body_pos(cup), view.body_rot(cup))
        axis = cup_rot[:, 2]
        down = np.array([0.0, 0.0, -1.0])
        w = np.cross(axis, down)
        angle = float(np.arctan2(np.linalg.norm(w), axis @ down))
        upright = axis_angle_to_matrix(w, angle) if np.linalg.norm(w) > 1e-9 else np.eye(3)
        r = upright @ ee_rot
        heading = float(np.arctan2(r[1, 0], r[0, 0]))
        return axis_angle_to_matrix([0.0, 0.0, 1.0], azimuth - heading) @ r

    return fn


def cup_segments(frame: ArmFrame, cup: str, goal) -> list[Segment]:
    """Take ``cup`` from the side, turn it over in the air and set it down with its origin at ``goal(view)``.

    The gripper points away from the arm's mount throughout; at the mat that is across the row of
    bottom cups, so the fingers (closing along the row) stay off a neighbouring cup. Keeping to that
    heading on the way lets the waist take up the change of direction, so the wrist, near one of
    its stops while the cup is upside down, never has to.
    """
    return take_and_upend(frame, cup) + set_down(frame, cup, goal)


def take_and_upend(frame: ArmFrame, cup: str) -> list[Segment]:
    """Close in on the upright cup with the gripper level, lift it and turn it upside down in the hand."""
    arm = frame.arm
    cache: dict[str, np.ndarray] = {}

    def grasp_point(view: "SimView") -> np.ndarray:
        cache["at"] = base_point(view, cup_centre(view, cup))
        cache["az"] = np.array(frame.azimuth(cache["at"]))
        return cache["at"]

    def approach(view: "SimView") -> np.ndarray:
        az = float(cache["az"])
        return np.array([np.cos(az), np.sin(az), 0.0])

    def pick_rot(view: "SimView") -> np.ndarray:
        grasp_point(view)
        return level_rot(float(cache["az"]), -ROLL_MARGIN)

    def lifted(view: "SimView") -> np.ndarray:
        ee = np.asarray(view.ee_pose_base(arm)[0], dtype=float)
        return np.array([ee[0], ee[1], base_point(view, [0.0, 0.0, scene.TABLE_HEIGHT + LIFT_HEIGHT])[2]])

    return [
        # Line up behind the cup with the open fingers level, then close in along the approach.
        Move(
            lambda v: grasp_point(v) - approach(v) * APPROACH_BACK + [0.0, 0.0, 0.05],
            pick_rot,
            gripper=OPEN,
            speed=0.3,
            angular_speed=1.5,
            tol=0.02,
        ),
        Move(lambda v: cache["at"] - approach(v) * APPROACH_BACK, None, speed=0.2),
        Move(lambda v: cache["at"], None, speed=0.12, tol=0.006),
        Grip(CLOSED, 0.6),
        Move(lifted, None, speed=0.2),
        # Half a turn of the wrist about the gripper's axis, in two quarter turns (a half turn has no
        # shortest way round); the second is measured from the cup, to leave it plumb.
        Move(
            lifted,
            lambda v: level_rot(float(cache["az"]), np.pi / 2 - ROLL_MARGIN),
            speed=0.2,
            angular_speed=1.5,
            timeout=1.5,
        ),
        Move(lifted, lambda v: upended_rot(arm, cup, float(cache["az"]))(v), speed=0.2, angular_speed=1.5, timeout=1.5),
    ]


def set_down(frame: ArmFrame, cup: str, goal) -> list[Segment]:
    """Carry the upside-down cup to ``goal(view)``, let go, back off and turn the wrist level again."""
    arm = frame.arm

    def here_az(view: "SimView") -> float:
        return frame.azimuth(view.ee_pose_base(arm)[0])

    def goal_w(offset):
        return lambda view: np.asarray(goal(view), dtype=float) + offset

    return [
        Move(
            carry_target(arm, body_origin(cup), goal_w([0.0, 0.0, 0.04])),
            lambda v: upended_rot(arm, cup, frame.azimuth(base_point(v, goal(v))))(v),
            speed=0.25,
            angular_speed=1.0,
        ),
        Move(carry_target(arm, body_origin(cup), goal_w([0.0, 0.0, 0.004])), None, speed=0.06, tol=0.004),
        Grip(OPEN, 0.4),
        Move(ee_backward(arm, RELEASE_BACK), None, speed=0.12, tol=0.015, timeout=1.0),
        Move(ee_offset(arm, (0.0, 0.0, 0.06)), None, speed=0.2),
        # Turn the wrist back the way it came before anything else: from this end of its range the
        # IK would reach the next pose by flipping the forearm over instead.
        Move(
            ee_offset(arm, (0.0, 0.0, 0.0)),
            lambda v: level_rot(here_az(v), np.pi / 2),
            speed=0.2,
            angular_speed=1.5,
            timeout=1.0,
        ),
        Move(
            ee_offset(arm, (0.0, 0.0, 0.0)),
            lambda v: level_rot(here_az(v), 0.0),
            speed=0.2,
            angular_speed=1.5,
            timeout=1.0,
        ),
    ]
