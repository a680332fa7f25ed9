"""``aloha``: the static bimanual ViperX pair of gym-aloha, mounted on the table top, plus a head camera."""

from __future__ import annotations

import mujoco
import numpy as np

from sim import scene
from sim.robots import vx300s
from sim.robots.robot_info import RobotInfo

# gym-aloha's mounts (-0.469, 0.5) and (0.469, 0.5), turned so that gym-aloha's +y is our +x:
# the arms face each other across the table.
MOUNTS = {"left": ((0.5, 0.469), -np.pi / 2), "right": ((0.5, -0.469), np.pi / 2)}
# The overhead "cam_high": behind the arms' line, looking 62 deg down at the workspace middle.
HEAD_CAMERA_POS = (0.2, 0.0, scene.TABLE_HEIGHT + 0.65)
HEAD_CAMERA_PITCH = np.deg2rad(61.7)


def _add_head_camera(spec: mujoco.MjSpec) -> None:
    p = HEAD_CAMERA_PITCH
    cam = spec.worldbody.add_camera(name="head", pos=list(HEAD_CAMERA_POS), fovy=70.0)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = [0.0, -1.0, 0.0, np.sin(p), 0.0, np.cos(p)]


def build() -> tuple[mujoco.MjSpec, RobotInfo]:
    spec = mujoco.MjSpec()
    spec.modelname = "aloha"
    scene.set_physics_options(spec)
    scene.add_floor_and_lights(spec)
    _add_head_camera(spec)
    arms = {}
    for side, ((x, y), yaw) in MOUNTS.items():
        frame = spec.worldbody.add_frame()
        arms[side] = vx300s.attach_arm(spec, frame, side, (x, y, scene.TABLE_HEIGHT), yaw)
    info = RobotInfo(
        name="aloha",
        has_base=False,
        has_lift=False,
        has_head=False,
        arms=arms,
        cameras=("head", arms["left"].camera, arms["right"].camera),
    )
    return spec, info
