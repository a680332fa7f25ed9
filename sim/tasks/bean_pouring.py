"""Bean Pouring (bimanual): bring the basin to the middle, lift the bag of beans over it, take the bag by
its bottom with the other hand and tip the beans out into the basin.

Rubric (report appendix): move basin (2), bag above (2), grasp bottom (3), pour (3).

"Move basin" is the basin standing within :data:`CENTER_TOL` of the table's centre; "bag above" the
bag held up with its bottom above the basin's rim and its middle over the basin; "grasp bottom" a
hand holding the lifted bag with its end effector in the bag's lower part; "pour" at least
:data:`POUR_SHARE` of the beans inside the basin.

Simplification: the bag is a rigid, open-topped pouch (a thin box of walls); the beans are
:data:`~sim.tasks.granules.BEANS`, 30 small spheres. The expert does what people do with a bag that
is too full to tip from the top: one hand lifts it by the mouth, the other takes the bottom, the
first lets go and the second turns the bag over (a roll of its wrist about its own approach axis,
the ViperX's most reliable rotation) about the bag's mouth, which stays over the basin.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import granules
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_offset
from sim.tasks.objects import GRIPPABLE, Contact, Vec, _geom, _inertial, color, yaw_quat
from sim.tasks.primitives import (
    CLOSED,
    OPEN,
    ArmFrame,
    Grip,
    Home,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Ready,
    Segment,
    arm_frames,
    base_point,
    body_yaw_base,
    grasp_yaw,
    pick,
    ready_both,
    top_down_rot,
)
from sim.tasks.tilt import TiltAbout, side_grasp_rot
from sim.tasks.vessels import VesselShape, add_vessel

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

BASIN = VesselShape(radius=0.085, height=0.05, wall=0.006, floor=0.006, segments=14)
# The basin slides on the table (its friction governs that pair) while the fingers' 1.5 wins the pinch.
BASIN_CONTACT = Contact(friction=(0.4, 0.005, 0.0001))
BAG_HALF = (0.045, 0.02, 0.065)  # outer half extents: width (body x), thickness (body y), height
BAG_WALL = 0.003
BEANS = granules.BEANS
POUR_SHARE = 0.5
CENTER_TOL = 0.03
LIFT = 0.03
BOTTOM_SHARE = 0.4  # "the bag's bottom": its lower 40 %
RIM_PINCH_DEPTH = 0.004
# Top-down across the bag's mouth, from outside: fingertips 2.6 cm below its top edge.
MOUTH_GRASP = PickPlaceParams(grasp_dz=-0.012, hover=0.10, close_time=0.6)
BOTTOM_INSET = 0.025  # how far the bottom grasp's EE reaches in past the bag's side edge
BOTTOM_DZ = 0.035  # EE above the bag's underside for the bottom grasp
ABOVE_RIM = 0.04  # bag underside above the basin's rim when held over it
POUR_ANGLE = np.deg2rad(175.0)
FLAT_ANGLE = np.deg2rad(75.0)  # first part of the turn, high above the basin
MOUTH_OVER_RIM = 0.04  # the mouth's height above the basin's rim while the beans pour out


def center() -> tuple[float, float]:
    """The middle of the shared workspace (world xy); read lazily because ``sim.scene`` imports this package."""
    return float(np.mean(scene.WORKSPACE.x)), float(np.mean(scene.WORKSPACE.y))


def bean_names() -> list[str]:
    return granules.granule_names("bean", BEANS.count)


def beans_in_basin(view: "SimView") -> int:
    return granules.count_in_cylinder(view, bean_names(), "basin", BASIN.inner_radius, 0.0, BASIN.height + BEANS.radius)


def bag_center(view: "SimView") -> np.ndarray:
    return view.body_pos("bag") + view.body_rot("bag")[:, 2] * BAG_HALF[2]


def bag_mouth(view: "SimView") -> np.ndarray:
    return view.body_pos("bag") + view.body_rot("bag")[:, 2] * 2 * BAG_HALF[2]


def bag_lowest(view: "SimView") -> float:
    """World height of the bag's lowest corner."""
    rot = view.body_rot("bag")
    corners = np.array(
        [[sx * BAG_HALF[0], sy * BAG_HALF[1], sz * BAG_HALF[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )  # (8, 3) about the centre
    return float(np.min(bag_center(view)[2] + corners @ rot[2]))


def add_bag(
    parent: mujoco.MjsBody, name: str, pos: Vec, yaw: float, rgba: str | Vec = "brown", mass: float = 0.05
) -> mujoco.MjsBody:
    """A rigid open pouch standing at ``pos`` (centre of its underside): a floor and four thin walls."""
    hx, hy, hz = BAG_HALF
    t = BAG_WALL / 2
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    body.add_freejoint(name=f"{name}/free")
    rgba_l = color(rgba)
    part = mass / 5
    box = mujoco.mjtGeom.mjGEOM_BOX
    _geom(body, f"{name}/floor", box, [hx, hy, t], rgba_l, GRIPPABLE, pos=[0, 0, t], mass=part)
    for sign, label in ((1, "p"), (-1, "n")):
        _geom(
            body, f"{name}/face_{label}", box, [hx, t, hz], rgba_l, GRIPPABLE, pos=[0, sign * (hy - t), hz], mass=part
        )
        _geom(
            body,
            f"{name}/side_{label}",
            box,
            [t, hy - 2 * t, hz],
            rgba_l,
            GRIPPABLE,
            pos=[sign * (hx - t), 0, hz],
            mass=part,
        )
    # A printed label on one face (visual only), so the camera sees which way up the bag is.
    _geom(
        body, f"{name}/label", box, [0.6 * hx, 0.0005, 0.3 * hz], color("yellow"), None, pos=[0, hy + 0.0005, 1.1 * hz]
    )
    _inertial(body, mass, BAG_HALF, ipos=[0.0, 0.0, hz])
    return body


@register
class BeanPouring(Task):
    name = "bean_pouring"
    title = "Bean Pouring"
    category = "deformable"
    description = "Pour beans from bag into basin; bimanual"
    robots = ("aloha",)
    steps = (
        RubricStep("move_basin", 2.0, "move basin"),
        RubricStep("bag_above", 2.0, "bag above"),
        RubricStep("grasp_bottom", 3.0, "grasp bottom"),
        RubricStep("pour", 3.0, "pour"),
    )
    max_steps = 900

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        side = float(rng.choice([-1.0, 1.0]))  # +1: the bag on the left (left arm lifts it), basin on the right
        cx, cy = center()
        basin = [cx + rng.uniform(-0.05, 0.05), cy - side * rng.uniform(0.13, 0.17)]
        bag = [cx + rng.uniform(-0.06, 0.06), cy + side * rng.uniform(0.15, 0.2)]
        return Layout(
            seed,
            {
                "side": side,
                "basin": np.round(basin, 4).tolist(),
                "basin_yaw": round(float(rng.uniform(0.0, 2 * np.pi / BASIN.segments)), 4),
                "bag": np.round(bag, 4).tolist(),
                # The bag's width (body x) runs across the table, between the arms, give or take.
                "bag_yaw": round(float(np.pi / 2 + rng.uniform(-0.3, 0.3)), 4),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        p = layout.params
        yaw = p["basin_yaw"]
        add_vessel(
            spec.worldbody,
            "basin",
            [*p["basin"], z],
            BASIN,
            (0.2, 0.45, 0.75, 1.0),
            mass=0.15,
            quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
            contact=BASIN_CONTACT,
            priority=1,
            inner_rgba=(0.85, 0.9, 0.95, 1.0),
        )
        add_bag(spec.worldbody, "bag", [*p["bag"], z], p["bag_yaw"], (0.72, 0.58, 0.4, 1.0))
        c, s = np.cos(p["bag_yaw"]), np.sin(p["bag_yaw"])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        inner = (BAG_HALF[0] - BAG_WALL, BAG_HALF[1] - BAG_WALL)
        pts = granules.fill_points(BEANS.count, BEANS.radius, *inner)
        pts[:, 2] += BAG_WALL
        granules.add_granules(spec.worldbody, "bean", [*p["bag"], z], rot, pts, BEANS)

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Move the basin to the middle of the table and pour the beans from the bag into it.",
            steps=(
                "Slide the basin to the center of the table.",
                "Lift the bag by its mouth and hold it above the basin.",
                "Grasp the bottom of the bag with the other hand.",
                "Turn the bag over to pour the beans into the basin.",
            ),
            paraphrases=(
                "Center the basin, then empty the bag of beans into it using both hands.",
                "Put the basin in the middle and tip the beans out of the bag into the basin.",
                "With both arms, pour the bag of beans into the basin after moving it to the center.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        basin = view.body_pos("basin")
        basin_up = view.body_rot("basin")[2, 2] > np.cos(np.deg2rad(15.0))
        if basin_up and np.linalg.norm(basin[:2] - np.asarray(center())) < CENTER_TOL:
            done.add("move_basin")
        held = [arm for arm in view.robot.arms if view.is_grasped(arm, "bag")]
        lowest = bag_lowest(view)
        rim = float(basin[2]) + BASIN.height
        if held and lowest > rim and np.linalg.norm(bag_center(view)[:2] - basin[:2]) < BASIN.inner_radius:
            done.add("bag_above")
        if lowest > z + LIFT and any(self._at_bottom(view, arm) for arm in held):
            done.add("grasp_bottom")
        if basin_up and beans_in_basin(view) >= POUR_SHARE * BEANS.count:
            done.add("pour")
        return done

    @staticmethod
    def _at_bottom(view: "SimView", arm: str) -> bool:
        ee, _ = view.ee_pose(arm)
        local = view.body_rot("bag").T @ (ee - view.body_pos("bag"))
        return float(local[2]) < BOTTOM_SHARE * 2 * BAG_HALF[2]

    def expert(self, layout: Layout) -> PlannedExpert:
        bag_arm, basin_arm = ("left", "right") if layout.params["side"] > 0 else ("right", "left")

        def plan(view: "SimView"):
            frames = arm_frames(view)
            # No automatic retreats: from the bottom grasp on, both hands hold the bag in turn.
            return [
                ready_both(),
                (basin_arm, drag_basin_segments(view, frames[basin_arm])),
                # Ready untwists the wrist (a yaw), Home then only pitches it up: the horizontal bottom
                # grasp starts from there without the IK rolling the forearm half a turn on the way.
                {basin_arm: [Ready(), Home()], bag_arm: lift_bag_segments(frames[bag_arm])},
                (basin_arm, bottom_grasp_segments(basin_arm)),
                (bag_arm, [Grip(OPEN, 0.4), Move(ee_offset(bag_arm, (0.0, 0.0, 0.05)), None, speed=0.2)]),
                {bag_arm: [Home()], basin_arm: pour_segments(basin_arm)},
            ]

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def rim_grasp(view: "SimView", frame: ArmFrame) -> tuple[np.ndarray, float]:
    """(EE point (base frame), closing yaw) pinching a wall segment of the basin radially.

    Of the segments, the one whose radial direction is nearest the arm's untwisted closing yaw, with
    reach as tie-break: a wrist twisted by a quarter turn tends to come back from the drag with its
    forearm rolled half a turn, at its joint limits.
    """
    centre = base_point(view, view.body_pos("basin"))
    yaw0 = body_yaw_base(view, "basin")
    r_mid = BASIN.radius - BASIN.wall / 2
    thetas = yaw0 + 2 * np.pi * np.arange(BASIN.segments) / BASIN.segments
    points = centre + r_mid * np.stack([np.cos(thetas), np.sin(thetas), np.zeros_like(thetas)], axis=1)  # (n, 3)
    ref = frame.yaw_at(centre)
    twist = np.abs(np.angle(np.exp(2j * (thetas - ref)))) / 2  # mod pi: the fingers are interchangeable
    k = int(np.argmin(twist + 0.5 * np.array([frame.reach(p) for p in points])))
    point = points[k].copy()
    point[2] = centre[2] + BASIN.height - RIM_PINCH_DEPTH
    return point, grasp_yaw(float(thetas[k]), frame.yaw_at(point), np.pi)


def drag_basin_segments(view: "SimView", frame: ArmFrame) -> list[Segment]:
    """Pinch the basin's near wall and slide the basin to the centre of the table."""
    point, yaw = rim_grasp(view, frame)
    rot = top_down_rot(yaw)
    shift = base_point(view, [*center(), scene.TABLE_HEIGHT]) - base_point(view, view.body_pos("basin"))
    shift[2] = 0.0
    return [
        Move(point + [0.0, 0.0, 0.10], rot, gripper=OPEN, speed=0.3, angular_speed=1.2),
        Move(point, rot, speed=0.15, tol=0.006),
        Grip(CLOSED, 0.6),
        Move(point + shift, rot, speed=0.08, timeout=2.0),
        Grip(OPEN, 0.4),
        Move(point + shift + [0.0, 0.0, 0.10], rot, speed=0.2),
    ]


def _bag_axes_base(view: "SimView") -> tuple[np.ndarray, np.ndarray]:
    _, rot = view.to_base(view.body_pos("bag"), view.body_rot("bag"))
    return rot[:, 0], rot[:, 1]  # width, thickness directions


def lift_bag_segments(frame: ArmFrame) -> list[Segment]:
    """Take the bag's mouth top-down, across its thickness, and hold the bag up over the basin."""
    arm = frame.arm

    def mouth(v: "SimView") -> np.ndarray:
        return base_point(v, bag_mouth(v))

    def grasp_rot(v: "SimView") -> np.ndarray:
        _, across = _bag_axes_base(v)
        return top_down_rot(grasp_yaw(float(np.arctan2(across[1], across[0])), frame.yaw_at(mouth(v)), np.pi))

    def over_basin(dz: float):
        # The bag's underside centred over the basin, ``dz`` above its rim.
        return lambda v: v.body_pos("basin") + [0.0, 0.0, BASIN.height + dz]

    return [
        *pick(mouth, grasp_rot, MOUTH_GRASP),
        Move(ee_offset(arm, (0.0, 0.0, 0.12)), None, speed=0.2),
        Move(carry_target(arm, body_origin("bag"), over_basin(ABOVE_RIM)), None, speed=0.2, tol=0.008),
    ]


def _bottom_approach(view: "SimView", arm: str) -> tuple[np.ndarray, np.ndarray]:
    """(EE point, rotation), base frame, of a horizontal grasp across the bag's thickness at its bottom.

    The approach runs along the bag's width, from the side that faces the arm's mount.
    """
    width, _ = _bag_axes_base(view)
    width = width - width[2] * np.array([0.0, 0.0, 1.0])
    width /= np.linalg.norm(width)
    mount = base_point(view, view.body_pos(view.robot.arms[arm].root_body))
    origin = base_point(view, view.body_pos("bag"))
    u = width if width @ (origin - mount) > 0 else -width  # pointing away from the mount
    point = origin - u * (BAG_HALF[0] - BOTTOM_INSET) + [0.0, 0.0, BOTTOM_DZ]
    return point, side_grasp_rot(u, view.ee_pose_base(arm)[1])


def bottom_grasp_segments(arm: str) -> list[Segment]:
    cache: dict[str, np.ndarray] = {}

    def plan(v: "SimView") -> np.ndarray:
        cache["at"], cache["rot"] = _bottom_approach(v, arm)
        return cache["at"] - 0.09 * cache["rot"][:, 0]

    return [
        Move(plan, lambda v: cache["rot"], gripper=OPEN, speed=0.3, angular_speed=1.5),
        Move(lambda v: cache["at"], None, speed=0.1, tol=0.006),
        Grip(CLOSED, 0.7),
    ]


def pour_segments(arm: str) -> list[Segment]:
    """Turn the bag over about its mouth (which stays over the basin's middle), shake it out, turn it back.

    Turning about the mouth rather than the middle keeps the beans from being flung past the rim as
    the mouth swings through the horizontal.
    """
    axis: dict[str, np.ndarray] = {}

    def pivot(v: "SimView") -> np.ndarray:
        return base_point(v, bag_mouth(v))

    def roll_axis(v: "SimView") -> np.ndarray:
        axis["u"] = np.asarray(v.ee_pose_base(arm)[1][:, 0], dtype=float)
        return axis["u"]

    def turn(angle: float, speed: float, hold: float = 0.0, dz: float = 0.0) -> TiltAbout:
        return TiltAbout(pivot, lambda v: axis["u"], angle, angular_speed=speed, hold=hold, shift=(0.0, 0.0, dz))

    # Until the bag lies about flat its body hangs below the mouth, so the bag only comes down to the
    # rim (where the beans drop a short way, without scattering) once it has turned past that.
    drop = -(2 * BAG_HALF[2] + ABOVE_RIM - MOUTH_OVER_RIM)
    return [
        TiltAbout(pivot, roll_axis, FLAT_ANGLE, angular_speed=1.0),
        turn(POUR_ANGLE - FLAT_ANGLE, 0.5, hold=0.8, dz=drop),
        turn(-0.3, 2.0),
        turn(0.3, 2.0, hold=0.8),
        turn(-(POUR_ANGLE - FLAT_ANGLE), 1.0, dz=-drop),
        turn(-FLAT_ANGLE, 1.0),
    ]
