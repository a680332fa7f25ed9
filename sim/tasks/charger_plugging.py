"""Charger Plugging: pick up a charger plug, turn it to face the outlet and push its blades into the slots.

Rubric (report appendix): pick up (2), grip (3), insert (4), retract (1).

The outlet (:func:`sim.tasks.fixtures.add_outlet`) stands on the table, its face towards the
robot; its two slots leave ~1.5 mm around each blade, so the blades only enter when they are
aligned with the slots to a few millimetres. The plug lies flat with its blades pointing away
from the socket axis. "Pick up" is the plug held and lifted; "grip" a stable aligned grasp: held,
off the table, the blades within ``ALIGN_TOL`` of the socket axis; "insert" both blade tips at
least ``INSERT_DEPTH`` inside their slots (measured from the plug's and the outlet's poses);
"retract" the plug still in and both arms back at rest and empty.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import carry_target, ee_offset
from sim.tasks.fixtures import OutletShape, add_outlet
from sim.tasks.objects import GRIPPABLE, Contact, _geom, _inertial, color, yaw_quat
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    Wait,
    arm_frames,
    base_point,
    best_arm,
    home_both,
    pick,
    ready_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

OUTLET = OutletShape()
PLUG_HALF = (0.025, 0.017, 0.013)  # the plug's body (x along the blades)
BLADE_HALF = (0.0075, 0.0008, 0.0032)  # 15 mm long, 1.6 mm thick, 6.4 mm tall
BLADE_SPACING = OUTLET.slot_spacing
# Blades slide in easily (their low friction wins the pair); the body keeps the usual grip.
BLADE_CONTACT = Contact(friction=(0.3, 0.005, 0.0001))
PLUG_COLORS = ("white", "black", "grey")
LIFT = 0.03
ALIGN_TOL = np.deg2rad(10.0)
INSERT_DEPTH = 0.008  # blade tips this far into the slots [m]; full insertion is 15 mm
SLOT_MARGIN = 0.0005  # a tip counts as in its slot within the opening plus this
# EE 6 mm above the plug's centre: the fingertips (1.4 cm below the EE) stay ~6 mm above the table.
GRASP = PickPlaceParams(grasp_dz=0.006, hover=0.10, close_time=0.6)
GRASP_BACK = 0.010  # the finger pads (2.7 cm wide) close this far behind the body's centre: 1.3 cm off the face when in
PRE_INSERT = 0.02  # blade tips this far in front of the slot entries before the push (1.2 cm out of the face)
PUSH_PAST = 0.003  # the push aims this far past full insertion: the recess floor stops it


def blade_tips_local() -> np.ndarray:
    """(2, 3) the blade tips' centres in the plug's frame."""
    x = PLUG_HALF[0] + 2 * BLADE_HALF[0]
    s = BLADE_SPACING / 2
    return np.array([[x, -s, 0.0], [x, s, 0.0]])


def add_plug(parent: mujoco.MjsBody, name: str, pos, yaw: float, rgba: str, mass: float = 0.05) -> mujoco.MjsBody:
    """A charger plug: a box body with two flat blades along its +x and a cable stub at the back."""
    body = parent.add_body(name=name, pos=[float(p) for p in pos], quat=yaw_quat(yaw))
    body.add_freejoint(name=f"{name}/free")
    hx, hy, hz = PLUG_HALF
    _geom(body, f"{name}/body", mujoco.mjtGeom.mjGEOM_BOX, PLUG_HALF, color(rgba), GRIPPABLE, mass=mass * 0.9)
    bx = hx + BLADE_HALF[0]
    for k, y in enumerate((-BLADE_SPACING / 2, BLADE_SPACING / 2)):
        _geom(
            body,
            f"{name}/blade{k}",
            mujoco.mjtGeom.mjGEOM_BOX,
            BLADE_HALF,
            (0.8, 0.75, 0.5, 1.0),
            BLADE_CONTACT,
            pos=[bx, y, 0.0],
            mass=mass * 0.05,
            priority=1,
        )
    along_x = [float(np.cos(np.pi / 4)), 0.0, float(np.sin(np.pi / 4)), 0.0]
    _geom(
        body,
        f"{name}/cable",
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        [0.004, 0.02],
        color("black"),
        None,
        pos=[-hx - 0.02, 0.0, 0.0],
        quat=along_x,
    )
    _inertial(body, mass, [hx + BLADE_HALF[0], hy, hz], ipos=[0.002, 0.0, 0.0])
    return body


def plug_axis(view: "SimView") -> np.ndarray:
    return view.body_rot("plug")[:, 0]  # (3,) world, the way the blades point


def socket_axis(view: "SimView") -> np.ndarray:
    return view.body_rot("outlet")[:, 0]  # (3,) world, into the outlet


def axis_error(view: "SimView") -> float:
    """Angle between the blades and the socket axis [rad]."""
    return float(np.arccos(np.clip(plug_axis(view) @ socket_axis(view), -1.0, 1.0)))


def tips_in_outlet(view: "SimView") -> np.ndarray:
    """(2, 3) the blade tips in the outlet's frame (x: depth past the face)."""
    tips = view.body_pos("plug") + blade_tips_local() @ view.body_rot("plug").T
    return (tips - view.body_pos("outlet")) @ view.body_rot("outlet")


def inserted(view: "SimView", depth: float = INSERT_DEPTH) -> bool:
    """Both blade tips at least ``depth`` into their slots (past the recess floor), each inside its own slot."""
    tips = tips_in_outlet(view)
    slots = OUTLET.slot_centres()
    sy, sz = OUTLET.slot_half
    lateral = np.abs(tips[:, 1:] - slots[:, 1:])  # (2, 2) y, z offsets from the slot centres
    return bool(
        np.all(tips[:, 0] - slots[:, 0] >= depth)
        and np.all(lateral[:, 0] <= sy + SLOT_MARGIN)
        and np.all(lateral[:, 1] <= sz + SLOT_MARGIN)
    )


def socket_entry(view: "SimView") -> np.ndarray:
    return view.data.site("outlet/socket").xpos.copy()  # (3,) world


@register
class ChargerPlugging(Task):
    name = "charger_plugging"
    title = "Charger Plugging"
    category = "fine-grained"
    description = "Pick up charger plug and insert into outlet; sub-cm alignment"
    robots = ("aloha",)
    steps = (
        RubricStep("pick_up", 2.0, "pick up"),
        RubricStep("grip", 3.0, "grip"),
        RubricStep("insert", 4.0, "insert"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 700

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        side = float(rng.choice([-1.0, 1.0]))  # which side of the table the plug lies on
        outlet = [rng.uniform(0.61, 0.64), rng.uniform(-0.06, 0.06)]
        plug = [rng.uniform(0.39, 0.5), side * rng.uniform(0.12, 0.19)]
        # Blades turned 30-110 degrees away from the socket axis, so the grip must re-align them.
        turn = float(rng.choice([-1.0, 1.0]) * rng.uniform(np.deg2rad(30.0), np.deg2rad(110.0)))
        return Layout(
            seed,
            {
                "outlet": np.round(outlet, 4).tolist(),
                "outlet_yaw": round(float(rng.uniform(-0.1, 0.1)), 4),
                "plug": np.round(plug, 4).tolist(),
                "plug_yaw": round(turn, 4),
                "color": str(rng.choice(PLUG_COLORS)),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        ox, oy = layout.params["outlet"]
        oyaw = layout.params["outlet_yaw"]
        add_outlet(spec.worldbody, "outlet", [ox, oy, z], OUTLET, yaw=oyaw)
        px, py = layout.params["plug"]
        add_plug(
            spec.worldbody, "plug", [px, py, z + PLUG_HALF[2]], oyaw + layout.params["plug_yaw"], layout.params["color"]
        )

    def instruction(self, layout: Layout) -> Instruction:
        c = layout.params["color"]
        return Instruction(
            goal=f"Plug the {c} charger into the outlet.",
            steps=(
                f"Pick up the {c} charger plug.",
                "Turn the plug so its prongs face the outlet.",
                "Push the prongs all the way into the outlet's slots.",
                "Let go and return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Insert the {c} charger plug into the socket.",
                f"Pick up the {c} plug and plug it into the wall outlet.",
                "Connect the charger to the power outlet.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done: set[str] = set()
        held = predicates.held_by(view, "plug") is not None
        if predicates.lifted(view, "plug", z + PLUG_HALF[2], LIFT):
            done.add("pick_up")
        off_table = not view.in_contact("plug", "table")
        if held and off_table and axis_error(view) < ALIGN_TOL:
            done.add("grip")
        if inserted(view) and axis_error(view) < ALIGN_TOL:
            done.add("insert")
        if (
            {"pick_up", "grip", "insert"} <= (scored | done)
            and inserted(view)
            and predicates.retracted(view, predicates.home_ee_base(view), ["plug"])
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            plug_b = base_point(view, view.body_pos("plug"))
            entry_b = base_point(view, socket_entry(view))
            arm, _ = best_arm(frames, [plug_b, entry_b])
            return with_retreats([ready_both(), {arm: plug_segments(view, frames[arm])}, home_both()])

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def _wrap(a: float) -> float:
    return float(np.angle(np.exp(1j * a)))


def _yaw_of(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def grasp_yaw_for(view: "SimView", frame: ArmFrame) -> float:
    """Closing yaw (base frame) of a grasp across the plug's width that can be turned onto the socket axis.

    Of the two yaws across the width, the one that keeps the wrist nearest its untwisted yaw both
    at the plug and, after the turn onto the socket axis, at the outlet: the wrist turns through
    everything in between, and both ends must stay inside its range.
    """
    _, prot = view.to_base(view.body_pos("plug"), view.body_rot("plug"))
    _, orot = view.to_base(view.body_pos("outlet"), view.body_rot("outlet"))
    plug_yaw, socket_yaw = _yaw_of(prot[:, 0]), _yaw_of(orot[:, 0])
    at_plug = frame.yaw_at(base_point(view, view.body_pos("plug")))
    at_outlet = frame.yaw_at(base_point(view, socket_entry(view)))
    turn = _wrap(socket_yaw - plug_yaw) - (at_outlet - at_plug)  # of the wrist, from the plug to the outlet
    options = []
    for k in (0, 1):
        twist = _wrap(plug_yaw + np.pi / 2 + k * np.pi - at_plug)
        options.append((max(abs(twist), abs(twist + turn)), twist + at_plug))
    return float(min(options)[1])


def aligned_rot(arm: str):
    """Rotation callable: the EE orientation that turns the held plug's blades onto the socket axis, body up."""

    def fn(view: "SimView") -> np.ndarray:
        _, ee_rot = view.ee_pose_base(arm)
        _, plug_rot = view.to_base(view.body_pos("plug"), view.body_rot("plug"))
        _, out_rot = view.to_base(view.body_pos("outlet"), view.body_rot("outlet"))
        in_hand = ee_rot.T @ plug_rot  # the plug in the EE frame, as the grasp left it
        return out_rot @ in_hand.T

    return fn


def tips_mid(view: "SimView") -> np.ndarray:
    """(3,) world: midway between the blade tips."""
    return view.body_pos("plug") + view.body_rot("plug") @ blade_tips_local().mean(0)


def along_socket(distance: float):
    """World-point callable: ``distance`` along the socket axis from the slot entries' midpoint."""
    return lambda view: socket_entry(view) + socket_axis(view) * distance


def plug_segments(view: "SimView", frame: ArmFrame) -> list[Segment]:
    arm = frame.arm
    grasp_yaw = grasp_yaw_for(view, frame)

    def grasp_point(v: "SimView") -> np.ndarray:
        back = v.body_rot("plug")[:, 0] * GRASP_BACK
        return base_point(v, v.body_pos("plug") - back)

    lift = ee_offset(arm, (0.0, 0.0, 0.10))
    return [
        Move(
            lambda v: grasp_point(v) + [0.0, 0.0, 0.15],
            top_down_rot(grasp_yaw),
            gripper=OPEN,
            speed=0.3,
            angular_speed=1.5,
        ),
        *pick(grasp_point, top_down_rot(grasp_yaw), GRASP),
        Move(lift, None, speed=0.2),
        # Turn the blades onto the socket axis well above the table, then carry them to the outlet.
        Move(ee_offset(arm, (0.0, 0.0, 0.0)), aligned_rot(arm), speed=0.2, angular_speed=1.0, timeout=2.0),
        Move(carry_target(arm, tips_mid, along_socket(-PRE_INSERT - 0.03), (0.0, 0.0, 0.05)), None, speed=0.25),
        Move(carry_target(arm, tips_mid, along_socket(-PRE_INSERT)), None, speed=0.1, tol=0.004),
        Wait(timeout=0.3),
        # Re-aim from where the tips actually are (the hand sags a little under load), then push.
        Move(
            carry_target(arm, tips_mid, along_socket(-PRE_INSERT)), aligned_rot(arm), speed=0.05, tol=0.002, timeout=1.0
        ),
        Move(
            carry_target(arm, tips_mid, along_socket(2 * BLADE_HALF[0] + PUSH_PAST)),
            None,
            speed=0.025,
            tol=0.003,
            timeout=1.5,
        ),
        Grip(OPEN, 0.4),
        # Straight back off the plug along the socket axis before rising: the fingers clear the face.
        Move(back_off(arm, 0.04), None, speed=0.1, timeout=1.0),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
    ]


def back_off(arm: str, distance: float):
    """Target callable: the EE moved ``distance`` back out along the socket axis (base frame)."""

    def fn(view: "SimView") -> np.ndarray:
        _, rot = view.to_base(view.body_pos("outlet"), view.body_rot("outlet"))
        return np.asarray(view.ee_pose_base(arm)[0], dtype=float) - rot[:, 0] * distance

    return fn
