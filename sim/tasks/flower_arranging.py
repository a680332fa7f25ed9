"""Flower Arranging: pick up three flowers lying on the table and stand them in a vase.

Rubric (report appendix): per flower grasp (1.5) + place (1.5); 3 flowers, retract (1).

A flower is one rigid body: a capsule stem along body +x from its bottom end (the body origin) to a
round head. It lies on the table resting on its head and the stem's end, so the stem clears the
table enough for the fingers to close around it. The vase is a tall hollow cylinder welded to the
table. "Grasp" is a flower held and lifted; "place" a released flower whose stem end is inside the
vase (within its inner radius, below the rim) and whose stem is within ``UPRIGHT_TOL`` of vertical.

The expert grasps the stem top-down with the wrist's z axis pointing along the stem to the head,
lifts it and turns the gripper horizontal with its z axis up, which stands the flower upright in
the hand (as Cup Grasping uprights its cup); it then lowers the stem end into the vase and lets go.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import mujoco
import numpy as np

from sim import scene
from sim.rotations import axis_angle_to_matrix, matrix_to_quat
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, SimError, Task, register
from sim.tasks.carry import carry_target, ee_backward, ee_offset
from sim.tasks.in_hand import pitched_out, upright_here, upright_rot
from sim.tasks.objects import FIXTURE, GRIPPABLE, _geom, _inertial, color
from sim.tasks.primitives import (
    OPEN,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Ready,
    Segment,
    arm_frames,
    base_point,
    best_arm,
    home_both,
    pick,
    ready_both,
    top_down_rot,
    with_retreats,
)
from sim.tasks.vessels import VesselShape, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

N_FLOWERS = 3
STEM_LENGTH = 0.2  # stem end to head centre
STEM_RADIUS = 0.005
HEAD_RADIUS = 0.018
GRIP_AT = 0.14  # grasp point from the stem end: the fingers (6 cm along the stem) stay clear of the head
VASE = VesselShape(radius=0.037, height=0.13, wall=0.005, floor=0.006, segments=12)
UPRIGHT_TOL = np.deg2rad(35.0)
LIFT = 0.03
HEAD_COLORS = ("red", "yellow", "purple", "orange", "white")
# Lying, the stem rises from its end (resting on the table) to the head's centre.
REST_PITCH = float(np.arcsin((HEAD_RADIUS - STEM_RADIUS) / STEM_LENGTH))
# EE 8 mm above the stem's axis at the grasp point: fingertips ~8 mm above the table.
GRASP = PickPlaceParams(grasp_dz=0.008, hover=0.10, close_time=0.6)
CARRY_HEIGHT = 0.30  # EE above the table while the flower is turned and carried: its stem end clears the rim
# Where in the vase each flower's stem goes (vase frame, m): apart, so the stems do not meet on the way in.
SPOTS = ((0.013, 0.0), (-0.0065, 0.0113), (-0.0065, -0.0113))


def stem_end(view: "SimView", flower: str) -> np.ndarray:
    return view.body_pos(flower)  # (3,) world


def stem_axis(view: "SimView", flower: str) -> np.ndarray:
    return view.body_rot(flower)[:, 0]  # (3,) world, stem end -> head


def in_vase(view: "SimView", flower: str, vase_xy: Sequence[float]) -> bool:
    """The stem's end inside the vase's opening and below its rim, the stem within ``UPRIGHT_TOL`` of vertical."""
    end = stem_end(view, flower)
    radial = float(np.linalg.norm(end[:2] - np.asarray(vase_xy, dtype=float)))
    below_rim = scene.TABLE_HEIGHT < float(end[2]) < scene.TABLE_HEIGHT + VASE.height
    tilt = float(np.arccos(np.clip(stem_axis(view, flower)[2], -1.0, 1.0)))
    return radial < VASE.inner_radius and below_rim and tilt < UPRIGHT_TOL


def add_flower(
    parent: mujoco.MjsBody, name: str, pos: Sequence[float], quat: Sequence[float], head_rgba: str
) -> mujoco.MjsBody:
    """A flower: stem along body +x from the origin (its end) to a round head, with a visual centre and leaf."""
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=[float(q) for q in quat])
    body.add_freejoint(name=f"{name}/free")
    along_x = [float(np.cos(np.pi / 4)), 0.0, float(np.sin(np.pi / 4)), 0.0]
    green = color("green")
    _geom(
        body,
        f"{name}/stem",
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        [STEM_RADIUS, STEM_LENGTH / 2],
        green,
        GRIPPABLE,
        pos=[STEM_LENGTH / 2, 0, 0],
        quat=along_x,
        mass=0.015,
    )
    _geom(
        body,
        f"{name}/head",
        mujoco.mjtGeom.mjGEOM_SPHERE,
        [HEAD_RADIUS],
        color(head_rgba),
        FIXTURE,
        pos=[STEM_LENGTH, 0, 0],
        mass=0.008,
    )
    _geom(
        body,
        f"{name}/centre",
        mujoco.mjtGeom.mjGEOM_SPHERE,
        [0.008],
        color("yellow") if head_rgba != "yellow" else color("orange"),
        None,
        pos=[STEM_LENGTH + HEAD_RADIUS - 0.004, 0, 0],
    )
    _geom(
        body, f"{name}/leaf", mujoco.mjtGeom.mjGEOM_ELLIPSOID, [0.022, 0.009, 0.002], green, None, pos=[0.07, 0.0, 0.0]
    )
    _inertial(body, 0.023, [STEM_LENGTH / 2, 0.01, 0.01], ipos=[0.12, 0.0, 0.0])
    return body


def lying_quat(yaw: float) -> list[float]:
    """Orientation of a flower lying with its stem heading ``yaw`` (world), head end raised on the head."""
    rot = axis_angle_to_matrix([0, 0, 1], yaw) @ axis_angle_to_matrix([0, 1, 0], -REST_PITCH)
    return matrix_to_quat(rot).tolist()


@register
class FlowerArranging(Task):
    name = "flower_arranging"
    title = "Flower Arranging"
    category = "long-horizon"
    description = "Pick up 3 flowers and place into a vase"
    robots = ("aloha",)
    steps = (
        *(
            s
            for k in range(N_FLOWERS)
            for s in (
                RubricStep(f"grasp_{k + 1}", 1.5, f"grasp (flower {k + 1})"),
                RubricStep(f"place_{k + 1}", 1.5, f"place (flower {k + 1})"),
            )
        ),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 1500

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        vase = np.array([rng.uniform(0.56, 0.6), rng.uniform(-0.03, 0.03)])
        flowers = _sample_flowers(rng, vase)
        return Layout(
            seed,
            {
                "vase": vase.round(4).tolist(),
                "flowers": [[round(float(v), 4) for v in f] for f in flowers],  # (grasp x, grasp y, yaw)
                "colors": [str(c) for c in rng.choice(HEAD_COLORS, size=N_FLOWERS, replace=False)],
            },
        )

    def build(self, spec: mujoco.MjSpec, layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        vx, vy = layout.params["vase"]
        add_vessel(
            spec.worldbody,
            "vase",
            [vx, vy, z],
            VASE,
            (0.2, 0.45, 0.7, 1.0),
            free=False,
            contact=FIXTURE,
            inner_rgba=(0.1, 0.2, 0.35, 1.0),
        )
        for k, ((gx, gy, yaw), c) in enumerate(zip(layout.params["flowers"], layout.params["colors"])):
            end = _end_from_grasp(gx, gy, yaw)
            add_flower(spec.worldbody, f"flower_{k + 1}", [end[0], end[1], z + STEM_RADIUS], lying_quat(yaw), c)

    def instruction(self, layout: Layout) -> Instruction:
        colors = layout.params["colors"]
        steps = []
        for c in colors:
            steps += [f"Pick up the {c} flower by its stem.", f"Stand the {c} flower in the vase."]
        return Instruction(
            goal="Put the three flowers into the vase.",
            steps=(*steps, "Return both arms to their rest pose."),
            paraphrases=(
                "Arrange all three flowers in the vase, stems down.",
                f"Pick up the {', '.join(colors[:-1])} and {colors[-1]} flowers and place them in the vase.",
                "Stand each flower upright in the vase.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        rest = scene.TABLE_HEIGHT + STEM_RADIUS
        done = set()
        names = [f"flower_{k + 1}" for k in range(N_FLOWERS)]
        for k, f in enumerate(names):
            if predicates.lifted(view, f, rest, LIFT):
                done.add(f"grasp_{k + 1}")
            if predicates.held_by(view, f) is None and in_vase(view, f, layout.params["vase"]):
                done.add(f"place_{k + 1}")
        if {f"place_{k + 1}" for k in range(N_FLOWERS)} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), names
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT
        vase_w = np.array([*layout.params["vase"], z])

        def plan(view: "SimView"):
            frames = arm_frames(view)
            steps = []
            for k, (gx, gy, _) in enumerate(layout.params["flowers"]):
                arm, _ = best_arm(frames, [base_point(view, [gx, gy, z]), base_point(view, vase_w)])
                spot = vase_w + [*SPOTS[k], 0.0]
                steps.append((arm, flower_segments(view, arm, f"flower_{k + 1}", spot)))
            return with_retreats([ready_both(), *steps, home_both()])

        return PlannedExpert(plan)


def _end_from_grasp(gx: float, gy: float, yaw: float) -> np.ndarray:
    """(2,) world xy of the stem's end for a flower grasped at (gx, gy) heading ``yaw``."""
    d = np.array([np.cos(yaw), np.sin(yaw)])
    return np.array([gx, gy]) - GRIP_AT * np.cos(REST_PITCH) * d


def _segment_distance(a0, a1, b0, b1) -> float:
    """Shortest distance between the 2D segments a0-a1 and b0-b1 (sampled; exact enough for layouts)."""
    s = np.linspace(0.0, 1.0, 21)[:, None]
    pa = a0 + s * (a1 - a0)  # (21, 2)
    pb = b0 + s * (b1 - b0)
    return float(np.min(np.linalg.norm(pa[:, None] - pb[None], axis=2)))


def _sample_flowers(
    rng: np.random.Generator, vase: np.ndarray, restarts: int = 50, tries: int = 200
) -> list[tuple[float, float, float]]:
    """Three (grasp x, grasp y, yaw) with the heads towards the table's middle and the stems towards an arm.

    Each arm takes the flowers on its side (both sides get one); a flower's stem heading keeps that
    arm's wrist near its untwisted yaw. Flowers keep clear of each other (the fingers reach 6 cm
    across a stem) and of the vase; an early flower that leaves no room restarts the layout.
    """
    for _ in range(restarts):
        sides = [1.0, -1.0, float(rng.choice([1.0, -1.0]))]
        rng.shuffle(sides)
        out: list[tuple[float, float, float]] = []
        for side in sides:
            for _ in range(tries):
                g = np.array([rng.uniform(0.37, 0.55), side * rng.uniform(0.05, 0.15)])
                yaw = float(-side * np.pi / 2 + rng.uniform(-0.6, 0.6))
                if _fits(g, yaw, vase, out):
                    out.append((float(g[0]), float(g[1]), yaw))
                    break
        if len(out) == N_FLOWERS:
            return out
    raise SimError(f"could not lay out {N_FLOWERS} flowers clear of each other and the vase")


def _extent(g: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(stem end, far side of the head), world xy, of a flower grasped at ``g``."""
    end = _end_from_grasp(g[0], g[1], yaw)
    return end, end + (STEM_LENGTH + HEAD_RADIUS) * np.array([np.cos(yaw), np.sin(yaw)])


def _fits(g: np.ndarray, yaw: float, vase: np.ndarray, others: list[tuple[float, float, float]]) -> bool:
    end, head = _extent(g, yaw)
    # The open fingers reach 6 cm across the stem, and the palm above them is wider still: the grasp
    # point keeps well off the vase, the rest of the flower a little.
    on_table = 0.3 < min(end[0], head[0]) and max(end[0], head[0]) < 0.66
    if not on_table or np.linalg.norm(g - vase) < 0.14 or _segment_distance(end, head, vase, vase) < 0.09:
        return False
    for ox, oy, oyaw in others:
        o = np.array([ox, oy])
        a, b = _extent(o, oyaw)
        # Stems apart, and neither grasp point within the fingers' reach of the other flower.
        if (
            _segment_distance(end, head, a, b) < 0.05
            or _segment_distance(g, g, a, b) < 0.08
            or _segment_distance(o, o, end, head) < 0.08
        ):
            return False
    return True


# --- expert pieces -----------------------------------------------------------------------------------


def grasp_point(view: "SimView", flower: str) -> np.ndarray:
    """(3,) base frame: the stem's axis at ``GRIP_AT`` from its end."""
    return base_point(view, stem_end(view, flower) + GRIP_AT * stem_axis(view, flower))


def stem_grasp_rot(view: "SimView", flower: str) -> np.ndarray:
    """Top-down, fingers closing across the stem, EE z along the stem towards the head (so turning the
    gripper horizontal with EE z up stands the flower head-up)."""
    _, rot = view.to_base(view.body_pos(flower), view.body_rot(flower))
    a = rot[:, 0]
    return top_down_rot(float(np.arctan2(a[1], a[0])) + np.pi / 2)


def flower_segments(view: "SimView", arm: str, flower: str, spot_world: np.ndarray) -> list[Segment]:
    """Pick the flower by its stem, stand it up in the hand, lower its stem into the vase at ``spot_world``."""
    z = scene.TABLE_HEIGHT

    def at_grasp(v: "SimView") -> np.ndarray:
        return grasp_point(v, flower)

    def grasp_rot(v: "SimView") -> np.ndarray:
        return stem_grasp_rot(v, flower)

    def rot_up(v: "SimView") -> np.ndarray:
        return upright_rot(v, arm, spot_world)

    def raised(v: "SimView") -> np.ndarray:
        ee, _ = v.ee_pose_base(arm)
        return np.array([ee[0], ee[1], base_point(v, [0.0, 0.0, z + CARRY_HEIGHT])[2]])

    def end_point(v: "SimView") -> np.ndarray:
        return stem_end(v, flower)

    def over_spot(dz: float):
        return lambda v: np.asarray(spot_world, dtype=float) + [0.0, 0.0, dz]

    return [
        # Turn the wrist well above the stem: a large turn near the table can sweep the fingers into it.
        Move(lambda v: at_grasp(v) + [0.0, 0.0, 0.16], grasp_rot, gripper=OPEN, speed=0.3, angular_speed=1.2),
        *pick(at_grasp, grasp_rot, GRASP),
        Move(raised, None, speed=0.25),
        Move(raised, lambda v: pitched_out(v, arm), speed=0.15, angular_speed=1.0, timeout=2.0),
        Move(raised, lambda v: upright_here(v, arm), speed=0.15, angular_speed=1.0, timeout=1.0),
        Move(carry_target(arm, end_point, over_spot(VASE.height + 0.03)), rot_up, speed=0.2),
        Move(carry_target(arm, end_point, over_spot(0.04)), rot_up, speed=0.1, timeout=2.0),
        Grip(OPEN, 0.5),
        # Slide the open fingers off the stem along the gripper's axis before rising.
        Move(ee_backward(arm, 0.07), None, speed=0.15, tol=0.015, timeout=1.0),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
        # Back to gripper-down before anything else: straight from horizontal to the next top-down grasp,
        # the IK can wind the wrist into its limit.
        Ready(),
    ]
