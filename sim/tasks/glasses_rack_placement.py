"""Glasses Rack Placement: pick up a pair of glasses, bring them to the middle, turn them and set them on a rack.

Rubric (report appendix): pick up (2), center (2), adjust (2), rack (3), retract (1).

The glasses (one rigid body: two lenses, a bridge, hinges, temple arms ending in earpieces) stand
on the table, turned well away from the rack's heading. The rack is two rails across the table
on end plates; glasses sit on it with both temples across both rails, lenses hanging in front of
the front rail and earpieces behind the back one. "Pick up" is the glasses held and lifted;
"center" them held over the table's centre; "adjust" them held with their heading (seen from
above) within ``ALIGN_TOL`` of the rack's; "rack" them released, upright and aligned, resting on
the rack alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_offset
from sim.tasks.objects import FIXTURE, GRIPPABLE, _geom, _inertial, color, yaw_quat
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    arm_frames,
    base_point,
    home_both,
    pick,
    ready_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

BOX = mujoco.mjtGeom.mjGEOM_BOX
FRAME_COLORS = ("black", "brown", "red", "blue", "purple")
# Glasses, body frame: origin at the bridge's centre, temples along +x (the lenses face -x), z up.
LENS_HALF = (0.0015, 0.025, 0.018)
LENS_Y = 0.033  # lens centres either side of the bridge
LENS_Z = -0.013
BRIDGE_HALF = (0.004, 0.008, 0.005)  # the part the fingers pinch, across its 8 mm thickness
TEMPLE_Y = 0.059
TEMPLE_HALF = (0.06, 0.0015, 0.004)
TEMPLE_X = 0.065
EARPIECE_HALF = (0.006, 0.0015, 0.0165)
EARPIECE_X = 0.119
REST_HEIGHT = 0.031  # bridge centre above the surface the glasses stand on (lens and earpiece bottoms)
# Rack, body frame: origin on the table under where the bridge goes; the rails run along y.
RAIL_X = (0.03, 0.09)  # under the temples, behind the lenses and in front of the earpieces
RAIL_TOP = 0.07
RAIL_RADIUS = 0.004
RAIL_HALF_LENGTH = 0.089
PLATE_Y = 0.085
SLOT_HEIGHT = RAIL_TOP + TEMPLE_HALF[2]  # the bridge's height above the table once racked
LIFT = 0.03
CENTER_TOL = 0.03
ALIGN_TOL = np.deg2rad(10.0)
RACK_ALIGN_TOL = np.deg2rad(15.0)
RACK_TOL = (0.02, 0.025, 0.015)  # x, y, z of the bridge from its place on the rack
CARRY_HEIGHT = 0.16  # bridge height above the table while carried (earpieces clear the rack's rails)
# EE 4 mm above the bridge's middle: the fingertips reach 1 cm below it, in front of and behind the lenses.
GRASP = PickPlaceParams(grasp_dz=0.004, hover=0.08, close_time=0.5)


def center() -> np.ndarray:
    """(2,) the middle of the shared workspace (world xy); read lazily because ``sim.scene`` imports this package."""
    return np.array([float(np.mean(scene.WORKSPACE.x)), float(np.mean(scene.WORKSPACE.y))])


def glasses_parts() -> list[tuple[str, tuple[float, float, float], list[float], float, bool]]:
    """(name, half extents, centre, share of the mass, lens?) of each piece, in the glasses' frame.

    The temples and earpieces carry half the mass, as on real frames: it puts the centre of mass
    behind the front rail of the rack, so racked glasses rest on both rails instead of rocking on one.
    """
    parts = [("bridge", BRIDGE_HALF, [0.0, 0.0, 0.0], 1.0, False)]
    for side, s in (("l", 1.0), ("r", -1.0)):
        parts += [
            (f"lens_{side}", LENS_HALF, [0.0, s * LENS_Y, LENS_Z], 1.5, True),
            (f"hinge_{side}", (0.006, 0.003, 0.005), [0.004, s * TEMPLE_Y, 0.0], 0.5, False),
            (f"temple_{side}", TEMPLE_HALF, [TEMPLE_X, s * TEMPLE_Y, 0.0], 1.5, False),
            (f"earpiece_{side}", EARPIECE_HALF, [EARPIECE_X, s * TEMPLE_Y, EARPIECE_HALF[2] - REST_HEIGHT], 1.0, False),
        ]
    return parts


def add_glasses(parent: mujoco.MjsBody, name: str, pos, yaw: float, rgba: str, mass: float = 0.03) -> mujoco.MjsBody:
    """A pair of glasses with open temples, standing on its lenses and earpieces; ``pos`` is the bridge's centre."""
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    body.add_freejoint(name=f"{name}/free")
    parts = glasses_parts()
    total = sum(share for *_, share, _ in parts)
    lens_rgba = [0.75, 0.85, 0.95, 0.45]
    for part, half, at, share, lens in parts:
        _geom(
            body,
            f"{name}/{part}",
            BOX,
            half,
            lens_rgba if lens else color(rgba),
            GRIPPABLE,
            pos=at,
            mass=mass * share / total,
        )
    com = sum(np.asarray(at) * share for _, _, at, share, _ in parts) / total  # (3,)
    _inertial(body, mass, [0.063, TEMPLE_Y, 0.018], ipos=com)
    return body


def add_rack(parent: mujoco.MjsBody, name: str, pos, yaw: float) -> mujoco.MjsBody:
    """Two rails across end plates, welded in place; ``pos`` is on the table under the bridge's place."""
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    wood = color("wood")
    along_y = [float(np.cos(np.pi / 4)), float(np.sin(np.pi / 4)), 0.0, 0.0]  # cylinder axis z -> y
    for k, x in enumerate(RAIL_X):
        _geom(
            body,
            f"{name}/rail{k}",
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [RAIL_RADIUS, RAIL_HALF_LENGTH],
            color("grey"),
            FIXTURE,
            pos=[x, 0.0, RAIL_TOP - RAIL_RADIUS],
            quat=along_y,
        )
    hx = (RAIL_X[1] - RAIL_X[0]) / 2 + 0.012
    hz = (RAIL_TOP - 2 * RAIL_RADIUS) / 2
    for k, s in enumerate((1.0, -1.0)):
        _geom(body, f"{name}/plate{k}", BOX, [hx, 0.004, hz], wood, FIXTURE, pos=[sum(RAIL_X) / 2, s * PLATE_Y, hz])
    return body


def heading(view: "SimView", body: str) -> np.ndarray:
    return view.body_rot(body)[:, 0]  # (3,) world: the way the temples point


def aligned(view: "SimView", tol: float) -> bool:
    """The glasses' heading (their temples' direction, seen from above) within ``tol`` of the rack's.

    Seen from above, because glasses held by the bridge droop a little in the fingers.
    """
    a, b = heading(view, "glasses")[:2], heading(view, "rack")[:2]
    cos = float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-9)
    return cos > np.cos(tol)


def upright(view: "SimView", tol: float = np.deg2rad(15.0)) -> bool:
    return float(view.body_rot("glasses")[2, 2]) > np.cos(tol)


def racked(view: "SimView") -> bool:
    """Released, upright and aligned, its bridge at its place on the rack, touching the rack and not the table."""
    rel = view.body_rot("rack").T @ (view.body_pos("glasses") - view.body_pos("rack"))  # rack frame
    tx, ty, tz = RACK_TOL
    return bool(
        predicates.held_by(view, "glasses") is None
        and upright(view)
        and aligned(view, RACK_ALIGN_TOL)
        and abs(rel[0]) < tx
        and abs(rel[1]) < ty
        and abs(rel[2] - SLOT_HEIGHT) < tz
        and view.in_contact("glasses", "rack")
        and not view.in_contact("glasses", "table")
    )


@register
class GlassesRackPlacement(Task):
    name = "glasses_rack_placement"
    title = "Glasses Rack Placement"
    category = "rigid"
    description = "Pick up glasses, adjust, place on rack"
    robots = ("aloha",)
    steps = (
        RubricStep("pick_up", 2.0, "pick up"),
        RubricStep("center", 2.0, "center"),
        RubricStep("adjust", 2.0, "adjust"),
        RubricStep("rack", 3.0, "rack"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 600

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        side = float(rng.choice([-1.0, 1.0]))
        rack = [rng.uniform(0.58, 0.61), rng.uniform(-0.05, 0.05)]
        glasses = [rng.uniform(0.38, 0.45), side * rng.uniform(0.15, 0.2)]
        rack_yaw = float(rng.uniform(-0.15, 0.15))
        # Turned 45-100 degrees from the rack's heading, so the glasses must be turned in the hand.
        turn = float(rng.choice([-1.0, 1.0]) * rng.uniform(np.deg2rad(45.0), np.deg2rad(100.0)))
        return Layout(
            seed,
            {
                "rack": np.round(rack, 4).tolist(),
                "rack_yaw": round(rack_yaw, 4),
                "glasses": np.round(glasses, 4).tolist(),
                "glasses_yaw": round(rack_yaw + turn, 4),
                "color": str(rng.choice(FRAME_COLORS)),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        rx, ry = layout.params["rack"]
        add_rack(spec.worldbody, "rack", [rx, ry, z], layout.params["rack_yaw"])
        gx, gy = layout.params["glasses"]
        add_glasses(
            spec.worldbody, "glasses", [gx, gy, z + REST_HEIGHT], layout.params["glasses_yaw"], layout.params["color"]
        )

    def instruction(self, layout: Layout) -> Instruction:
        c = layout.params["color"]
        return Instruction(
            goal=f"Put the {c} glasses on the glasses rack.",
            steps=(
                f"Pick up the {c} glasses by the bridge.",
                "Bring them to the center of the table.",
                "Turn them so the lenses face you and the arms point at the rack.",
                "Set them on the rack, arms resting across both rails.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Hang the {c} glasses on the rack.",
                f"Pick up the {c} pair of glasses and place them on the display rack.",
                "Move the glasses to the middle, straighten them, and rest them on the rack.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        up = predicates.lifted(view, "glasses", z + REST_HEIGHT, LIFT)
        if up:
            done.add("pick_up")
        if up and np.linalg.norm(view.body_pos("glasses")[:2] - center()) < CENTER_TOL:
            done.add("center")
        if up and aligned(view, ALIGN_TOL):
            done.add("adjust")
        if racked(view):
            done.add("rack")
        others = {s.key for s in self.steps} - {"retract"}
        if others <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), ["glasses"]):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            arm = "left" if layout.params["glasses"][1] > 0 else "right"
            return with_retreats([ready_both(), {arm: glasses_segments(view, frames[arm])}, home_both()])

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def _wrap(a: float) -> float:
    return float(np.angle(np.exp(1j * a)))


def _yaw_base(view: "SimView", body: str) -> float:
    _, rot = view.to_base(view.body_pos(body), view.body_rot(body))
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def grasp_yaw_for(view: "SimView", frame: ArmFrame) -> float:
    """Closing yaw across the bridge (along the temples), of the two, the one that keeps the wrist least twisted.

    The wrist turns by the glasses' turn onto the rack's heading; of the two grasps it must stay
    inside its range at the pick and at the rack.
    """
    g_yaw, r_yaw = _yaw_base(view, "glasses"), _yaw_base(view, "rack")
    at_pick = frame.yaw_at(base_point(view, view.body_pos("glasses")))
    at_rack = frame.yaw_at(base_point(view, view.body_pos("rack")))
    turn = _wrap(r_yaw - g_yaw) - (at_rack - at_pick)
    options = []
    for k in (0, 1):
        twist = _wrap(g_yaw + k * np.pi - at_pick)
        options.append((max(abs(twist), abs(twist + turn)), twist + at_pick))
    return float(min(options)[1])


def rack_rot(arm: str):
    """Rotation callable: the EE turned about the vertical so the held glasses take the rack's heading."""

    def fn(view: "SimView") -> np.ndarray:
        _, ee_rot = view.ee_pose_base(arm)
        turn = _wrap(_yaw_base(view, "rack") - _yaw_base(view, "glasses"))
        c, s = np.cos(turn), np.sin(turn)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ ee_rot

    return fn


def glasses_segments(view: "SimView", frame: ArmFrame) -> list[Segment]:
    arm = frame.arm
    z = scene.TABLE_HEIGHT
    rot = top_down_rot(grasp_yaw_for(view, frame))

    def bridge(v: "SimView") -> np.ndarray:
        return base_point(v, v.body_pos("glasses"))

    def over_center(v: "SimView") -> np.ndarray:
        return np.array([*center(), z + CARRY_HEIGHT])

    def slot(dz: float):
        def fn(v: "SimView") -> np.ndarray:
            return v.body_pos("rack") + v.body_rot("rack") @ [0.0, 0.0, SLOT_HEIGHT + dz]

        return fn

    return [
        Move(lambda v: bridge(v) + [0.0, 0.0, 0.14], rot, gripper=OPEN, speed=0.3, angular_speed=1.5),
        *pick(bridge, rot, GRASP),
        Move(carry_target(arm, body_origin("glasses"), over_center), None, speed=0.25),
        # Turn about the bridge, which is between the fingers: the glasses stay over the centre.
        Move(ee_offset(arm, (0.0, 0.0, 0.0)), rack_rot(arm), speed=0.2, angular_speed=1.0, timeout=1.5),
        Move(carry_target(arm, body_origin("glasses"), slot(0.05)), None, speed=0.2),
        Move(carry_target(arm, body_origin("glasses"), slot(0.004)), rack_rot(arm), speed=0.06, tol=0.004),
        Grip(OPEN, 0.4),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]
