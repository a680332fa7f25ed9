"""The report's 26-D action interface (§2.2.3), shared by experts, teleop, recording and rollouts.

Layout (indices into the 26-vector)::

    0:3    left arm   xyz relative to the current EE position   (metres, robot-base frame)
    3:9    left arm   rotation relative to the current EE orientation, 6D (first two columns of R_rel)
    9      left arm   gripper opening in [0, 1] (larger = wider)
    10:20  right arm  same layout as the left arm
    20:23  base velocity (vx, vy in the base frame [m/s], yaw rate [rad/s])
    23     lift height (absolute, metres above its lowest position)
    24:26  head pan, tilt (absolute, radians)

Conventions: positions and rotations are expressed in the robot's base frame (x forward, y left,
z up). ``R_rel = R_target @ R_current.T`` so that ``R_target = R_rel @ R_current``; the identity
rotation is ``[1, 0, 0, 0, 1, 0]`` in 6D. Dimensions a robot lacks are masked by its DoF mask
(``aloha`` masks base, lift and head) and carry zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.rotations import matrix_to_rot6d, rot6d_to_matrix

ACTION_DIM = 26
ARMS = ("left", "right")

LEFT_POS, LEFT_ROT, LEFT_GRIP = slice(0, 3), slice(3, 9), 9
RIGHT_POS, RIGHT_ROT, RIGHT_GRIP = slice(10, 13), slice(13, 19), 19
BASE_VEL = slice(20, 23)
LIFT = 23
HEAD = slice(24, 26)

ARM_SLICES = {
    "left": (LEFT_POS, LEFT_ROT, LEFT_GRIP),
    "right": (RIGHT_POS, RIGHT_ROT, RIGHT_GRIP),
}

ACTION_NAMES: tuple[str, ...] = tuple(
    [f"{arm}_{n}" for arm in ARMS for n in ("dx", "dy", "dz", "r0", "r1", "r2", "r3", "r4", "r5", "gripper")]
    + ["base_vx", "base_vy", "base_wz", "lift", "head_pan", "head_tilt"]
)
assert len(ACTION_NAMES) == ACTION_DIM

IDENTITY_ROT6D = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])


def dof_mask(has_base: bool, has_lift: bool, has_head: bool) -> np.ndarray:
    """Boolean (26,) mask of the dimensions a robot actually actuates."""
    mask = np.ones(ACTION_DIM, dtype=bool)
    mask[BASE_VEL] = has_base
    mask[LIFT] = has_lift
    mask[HEAD] = has_head
    return mask


@dataclass
class EETarget:
    """An absolute end-effector target for one arm, in the robot-base frame."""

    pos: np.ndarray  # (3,)
    rot: np.ndarray  # (3, 3)
    gripper: float  # opening in [0, 1]


@dataclass
class WholeBodyTarget:
    """Everything a 26-D action can command, in absolute form."""

    arms: dict[str, EETarget]
    base_vel: np.ndarray  # (3,) vx, vy, wz
    lift: float
    head: np.ndarray  # (2,) pan, tilt


def arm_to_action(action: np.ndarray, arm: str, cur_pos: np.ndarray, cur_rot: np.ndarray, target: EETarget) -> None:
    """Write one arm's relative slice of ``action`` (in place) from an absolute target."""
    pos_s, rot_s, grip_i = ARM_SLICES[arm]
    action[pos_s] = np.asarray(target.pos) - np.asarray(cur_pos)
    action[rot_s] = matrix_to_rot6d(np.asarray(target.rot) @ np.asarray(cur_rot).T)
    action[grip_i] = float(np.clip(target.gripper, 0.0, 1.0))


def action_to_arm(action: np.ndarray, arm: str, cur_pos: np.ndarray, cur_rot: np.ndarray) -> EETarget:
    """Absolute EE target of one arm from a 26-D action and the current EE pose."""
    pos_s, rot_s, grip_i = ARM_SLICES[arm]
    rel = rot6d_to_matrix(action[rot_s])
    return EETarget(
        pos=np.asarray(cur_pos) + action[pos_s],
        rot=rel @ np.asarray(cur_rot),
        gripper=float(np.clip(action[grip_i], 0.0, 1.0)),
    )


def target_to_action(
    target: WholeBodyTarget, cur_pose: dict[str, tuple[np.ndarray, np.ndarray]], mask: np.ndarray
) -> np.ndarray:
    """26-D action from absolute targets; ``cur_pose[arm] = (pos (3,), rot (3,3))`` in the base frame."""
    action = np.zeros(ACTION_DIM)
    for arm in ARMS:
        pos, rot = cur_pose[arm]
        arm_to_action(action, arm, pos, rot, target.arms[arm])
    action[BASE_VEL] = target.base_vel
    action[LIFT] = target.lift
    action[HEAD] = target.head
    return np.where(mask, action, 0.0)


def action_to_target(action: np.ndarray, cur_pose: dict[str, tuple[np.ndarray, np.ndarray]]) -> WholeBodyTarget:
    """Inverse of :func:`target_to_action` (masked dims come back as zeros)."""
    action = np.asarray(action, dtype=float)
    if action.shape != (ACTION_DIM,):
        raise ValueError(f"expected a ({ACTION_DIM},) action, got shape {action.shape}")
    return WholeBodyTarget(
        arms={arm: action_to_arm(action, arm, *cur_pose[arm]) for arm in ARMS},
        base_vel=action[BASE_VEL].copy(),
        lift=float(action[LIFT]),
        head=action[HEAD].copy(),
    )
