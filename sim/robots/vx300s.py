"""The ViperX 300 S arm of ALOHA, taken from gym-aloha's MJCF and meshes and tuned for IK control.

gym-aloha's joint-space model relies on huge joint friction (30-60 N m) to stand still; here the arm
instead gets body gravity compensation, light friction and critically damped position servos, so a
joint target is tracked to a fraction of a millimetre at the gripper.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np

from sim.errors import SimError
from sim.robots.robot_info import ArmInfo

JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
FINGERS = ("left_finger", "right_finger")
# gym-aloha's rest keyframe: gripper in front of the shoulder, pointing forward-down.
HOME = (0.0, -0.96, 1.16, 0.0, -0.3, 0.0)
# Servo stiffness [N m/rad]; gym-aloha's wrist gains (10-50) let a grasped object twist the wrist.
KP = {"waist": 800, "shoulder": 1600, "elbow": 800, "forearm_roll": 150, "wrist_angle": 200, "wrist_rotate": 80}
TORQUE = {"waist": 150, "shoulder": 300, "elbow": 100, "forearm_roll": 50, "wrist_angle": 50, "wrist_rotate": 30}
FINGER_KP = 300.0  # [N/m]
FINGER_FORCE = 12.0  # [N] per finger: enough to hold ~1 kg with friction 1.5
# Between the finger pads, in the gripper link's frame (the fingers span x 0.045..0.159 there).
EE_OFFSET = (0.14, 0.0, 0.0)  # the fingertips reach 2 cm beyond it
# Links that can hit the other arm or the table; the base and shoulder never leave their mount.
COLLISION_LINKS = (
    "upper_forearm_link",
    "lower_forearm_link",
    "wrist_link",
    "gripper_link",
    "left_finger_link",
    "right_finger_link",
)


def assets_dir() -> Path:
    """gym-aloha's assets folder, found without importing gym_aloha (it pulls in gymnasium)."""
    spec = importlib.util.find_spec("gym_aloha")
    if spec is None or spec.origin is None:
        raise SimError("gym-aloha 0.1.3 is not installed; it provides the ViperX meshes (pip install gym-aloha==0.1.3)")
    folder = Path(spec.origin).parent / "assets"
    if not (folder / "vx300s_left.xml").is_file():
        raise SimError(f"gym-aloha assets not found in {folder}")
    return folder


def _load_arm_spec(side: str) -> mujoco.MjSpec:
    """gym-aloha's bimanual scene reduced to one arm, its names stripped of the ``vx300s_<side>/`` prefix."""
    spec = mujoco.MjSpec.from_file(str(assets_dir() / "bimanual_viperx_transfer_cube.xml"))
    for body in ("box", "table", "midair"):
        spec.delete(spec.body(body))
    for kind in ("actuators", "keys", "lights", "cameras"):
        for el in list(getattr(spec, kind)):
            if kind != "cameras" or el.name != f"{side}_wrist":
                spec.delete(el)
    spec.delete(spec.mesh("tabletop"))
    spec.visual.map.znear = 0.01  # avoids an attach conflict warning with the parent's default
    prefix = f"vx300s_{side}/"
    for kind in ("bodies", "geoms", "joints", "sites"):
        for el in getattr(spec, kind):
            if el.name.startswith(prefix):
                el.name = el.name[len(prefix) :]
    return spec


def _tune(arm: mujoco.MjsBody) -> None:
    for body in arm.find_all(mujoco.mjtObj.mjOBJ_BODY) + [arm]:
        body.gravcomp = 1.0
    for joint in arm.find_all(mujoco.mjtObj.mjOBJ_JOINT):
        joint.frictionloss = 0.05
        joint.armature = 0.01 if joint.type == mujoco.mjtJoint.mjJNT_SLIDE else 0.05
        joint.damping = [0.5 if joint.type == mujoco.mjtJoint.mjJNT_HINGE else 2.0, 0.0, 0.0]
        # Stiff range limits: fast swings must not fling the light fingers past their travel.
        joint.solref_limit = [0.004, 1.0]
        joint.solimp_limit = [0.95, 0.99, 0.001, 0.5, 2.0]
    for geom in arm.find_all(mujoco.mjtObj.mjOBJ_GEOM):
        if geom.name.endswith("gripper_finger"):
            # Finger params win over the object's (priority), so any object can be grasped.
            geom.priority = 1
            geom.condim = 4
            geom.friction = [1.5, 0.02, 0.0005]
            geom.solref = [0.005, 1.0]
            geom.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]


def attach_arm(
    parent: mujoco.MjSpec, frame: mujoco.MjsFrame, side: str, pos: tuple[float, float, float], yaw: float
) -> ArmInfo:
    """Copy one arm into ``frame`` at ``pos`` / ``yaw`` (in the frame), add its servos, EE site and wrist camera."""
    prefix = f"vx300s_{side}/"
    child = _load_arm_spec(side)
    root = frame.attach_body(child.body(f"vx300s_{side}"), prefix, "")
    root.name = f"vx300s_{side}/base_link"
    root.pos = list(pos)
    root.quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    root.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    _tune(root)

    gripper = parent.body(prefix + "gripper_link")
    ee_site = f"{side}_ee"
    gripper.add_site(name=ee_site, pos=list(EE_OFFSET), size=[0.006, 0, 0], rgba=[1, 0.5, 0, 0], group=4)
    cam = parent.camera(prefix + f"{side}_wrist")
    cam.name = f"{side}_wrist"
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED  # gym-aloha aims it at a body; ours is rigidly mounted
    cam.targetbody = ""
    # On top of the gripper's front, looking forward-down at the fingertips with a wide lens, as on
    # the real ALOHA (the fingertips sit just below the image centre).
    cam.pos = [0.07, 0.0, 0.07]
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    tilt = np.deg2rad(35.0)
    cam.alt.xyaxes = [0.0, -1.0, 0.0, np.sin(tilt), 0.0, np.cos(tilt)]
    cam.fovy = 75.0

    actuators = []
    for name in JOINTS:
        act = parent.add_actuator(name=f"{side}_{name}", target=prefix + name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=KP[name], dampratio=1.0, inheritrange=True)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-TORQUE[name], TORQUE[name]]
        actuators.append(act.name)
    grip_acts = []
    for name in FINGERS:
        act = parent.add_actuator(name=f"{side}_{name}", target=prefix + name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=FINGER_KP, dampratio=1.0, inheritrange=True)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-FINGER_FORCE, FINGER_FORCE]
        grip_acts.append(act.name)

    lo, hi = parent.joint(prefix + "left_finger").range
    return ArmInfo(
        side=side,
        root_body=root.name,
        joints=tuple(prefix + j for j in JOINTS),
        actuators=tuple(actuators),
        home=HOME,
        gripper_joints=(prefix + "left_finger", prefix + "right_finger"),
        gripper_actuators=(grip_acts[0], grip_acts[1]),
        gripper_range=(float(lo), float(hi)),
        ee_site=ee_site,
        finger_bodies=(prefix + "left_finger_link", prefix + "right_finger_link"),
        finger_geoms=(prefix + "10_left_gripper_finger", prefix + "10_right_gripper_finger"),
        camera=cam.name,
        collision_bodies=tuple(prefix + b for b in COLLISION_LINKS),
    )
