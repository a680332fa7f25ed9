"""``mobile_aloha``: the same two ViperX arms on a holonomic base with a lift and a pan/tilt head.

The base, lift and head come from ``assets/mobile_aloha.xml``; the arms are gym-aloha's, attached
side by side to the lift carriage, both facing forward. The base starts at the shared table's near
edge (see :mod:`sim.scene`), so the same task layouts suit both robots.
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from sim import scene
from sim.robots import vx300s
from sim.robots.robot_info import RobotInfo

MJCF = Path(__file__).parent / "assets" / "mobile_aloha.xml"
ARM_SPACING = 0.25  # each arm's mount is this far left/right of the base's centre line [m]


def build() -> tuple[mujoco.MjSpec, RobotInfo]:
    spec = mujoco.MjSpec.from_file(str(MJCF))
    scene.set_physics_options(spec)
    scene.add_floor_and_lights(spec)
    lift = spec.body("lift")
    arms = {}
    for side, y in (("left", ARM_SPACING), ("right", -ARM_SPACING)):
        arms[side] = vx300s.attach_arm(spec, lift.add_frame(), side, (0.0, y, 0.012), 0.0)
    base_pos = spec.body("base").pos
    lift_range = tuple(float(v) for v in spec.joint("lift").range)
    info = RobotInfo(
        name="mobile_aloha",
        has_base=True,
        has_lift=True,
        has_head=True,
        arms=arms,
        cameras=("head", arms["left"].camera, arms["right"].camera),
        base_body="base",
        base_home=(float(base_pos[0]), float(base_pos[1]), 0.0),
        base_joints=("base_x", "base_y", "base_yaw"),
        base_actuators=("base_x", "base_y", "base_yaw"),
        lift_joint="lift",
        lift_actuator="lift",
        lift_range=(lift_range[0], lift_range[1]),
        head_joints=("head_pan", "head_tilt"),
        head_actuators=("head_pan", "head_tilt"),
        head_ranges=tuple(
            (float(spec.joint(j).range[0]), float(spec.joint(j).range[1])) for j in ("head_pan", "head_tilt")
        ),
    )
    return spec, info
