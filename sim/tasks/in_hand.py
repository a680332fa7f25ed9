"""Turning a top-down grasped object in the hand: pitch the gripper out to horizontal, then level it.

A top-down grasp that is then turned until the gripper points horizontally, its z axis up, turns
whatever it holds by a quarter turn about the fingers' closing axis: a lying cup or flower stands
up, a box rolls onto its next face. Asked for in one move, that turn often makes the IK roll the
forearm half a turn instead of pitching the wrist, which leaves forearm roll and wrist rotate at
their limits for the rest of the episode; :func:`pitched_out` followed by :func:`upright_here`
splits it into a wrist-angle motion and a wrist-rotate motion.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from sim.rotations import axis_angle_to_matrix
from sim.tasks.primitives import base_point

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView


def upright_rot(view: "SimView", arm: str, toward_world: Sequence[float]) -> np.ndarray:
    """Gripper horizontal, pointing from the arm's mount towards ``toward_world``, EE z up (base frame)."""
    x = arm_azimuth(view, arm, base_point(view, toward_world))
    z = np.array([0.0, 0.0, 1.0])
    return np.column_stack([x, np.cross(z, x), z])


def arm_azimuth(view: "SimView", arm: str, point_base: Sequence[float]) -> np.ndarray:
    """(3,) horizontal unit vector (base frame) from the arm's mount towards ``point_base``."""
    mount = base_point(view, view.body_pos(view.robot.arms[arm].root_body))
    a = np.asarray(point_base, dtype=float) - mount
    a[2] = 0.0
    return a / np.linalg.norm(a)


def pitched_out(view: "SimView", arm: str) -> np.ndarray:
    """The current gripper-down pose pitched in the arm's own vertical plane until it points outwards.

    That is a wrist-angle motion alone; whatever lies along EE z then leans by the wrist's twist,
    which :func:`upright_here` takes out with the wrist-rotate joint.
    """
    ee, rot = view.ee_pose_base(arm)
    a = arm_azimuth(view, arm, ee)
    p = np.cross([0.0, 0.0, 1.0], a)
    turned = [axis_angle_to_matrix(p, s * np.pi / 2) @ rot for s in (1.0, -1.0)]
    return max(turned, key=lambda r: float(r[:, 0] @ a))


def upright_here(view: "SimView", arm: str) -> np.ndarray:
    """Gripper horizontal along the arm's current azimuth, EE z up (base frame)."""
    ee, _ = view.ee_pose_base(arm)
    x = arm_azimuth(view, arm, ee)
    z = np.array([0.0, 0.0, 1.0])
    return np.column_stack([x, np.cross(z, x), z])
