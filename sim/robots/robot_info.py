"""What the rest of ``sim`` needs to know about a robot: names of its joints, sites, cameras and actuators."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.action_space import ARMS, dof_mask


@dataclass(frozen=True)
class ArmInfo:
    """One ViperX arm; every name is a compiled-model name."""

    side: str  # "left" | "right"
    root_body: str  # the arm's mounting body
    joints: tuple[str, ...]  # 6 arm joints, base to wrist
    actuators: tuple[str, ...]  # position actuators of ``joints``, same order
    home: tuple[float, ...]  # (6,) joint angles of the rest posture
    gripper_joints: tuple[str, str]  # (left finger, right finger) slide joints
    gripper_actuators: tuple[str, str]
    gripper_range: tuple[float, float]  # left-finger travel (closed, open); the right finger mirrors it
    ee_site: str  # between the finger pads: what EE targets move
    finger_bodies: tuple[str, str]
    finger_geoms: tuple[str, str]
    camera: str
    collision_bodies: tuple[str, ...]  # links that IK keeps away from the other arm and fixtures


@dataclass(frozen=True)
class RobotInfo:
    name: str
    has_base: bool
    has_lift: bool
    has_head: bool
    arms: dict[str, ArmInfo]
    cameras: tuple[str, ...]
    base_body: str | None = None  # None: the base frame is fixed in the world (``base_home``)
    base_home: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw in the world at reset
    base_joints: tuple[str, ...] = ()  # slide x, slide y, hinge yaw (world-aligned)
    base_actuators: tuple[str, ...] = ()  # velocity actuators of ``base_joints``
    lift_joint: str | None = None
    lift_actuator: str | None = None
    lift_range: tuple[float, float] = (0.0, 0.0)
    head_joints: tuple[str, ...] = ()  # pan, tilt
    head_actuators: tuple[str, ...] = ()
    head_ranges: tuple[tuple[float, float], ...] = ()

    @property
    def dof_mask(self) -> np.ndarray:
        """(26,) bool: the action dimensions this robot actuates."""
        return dof_mask(self.has_base, self.has_lift, self.has_head)

    @property
    def ee_sites(self) -> dict[str, str]:
        return {a: self.arms[a].ee_site for a in ARMS}

    @property
    def finger_geoms(self) -> dict[str, tuple[str, str]]:
        return {a: self.arms[a].finger_geoms for a in ARMS}

    @property
    def finger_bodies(self) -> dict[str, tuple[str, str]]:
        return {a: self.arms[a].finger_bodies for a in ARMS}

    @property
    def arm_joints(self) -> dict[str, tuple[str, ...]]:
        return {a: self.arms[a].joints for a in ARMS}

    @property
    def gripper_joints(self) -> dict[str, tuple[str, str]]:
        return {a: self.arms[a].gripper_joints for a in ARMS}
