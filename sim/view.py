"""SimView: the read-only window on the simulation that rubrics, experts and the recorder use.

Poses come from MuJoCo's world-frame kinematics (``data.xpos`` & co.); the robot-base frame is
what 26-D actions are expressed in (see :mod:`sim.action_space`).
"""

from __future__ import annotations

from functools import cached_property

import mujoco
import numpy as np

from sim.errors import SimError
from sim.robots.robot_info import RobotInfo
from sim.rotations import axis_angle_to_matrix

CONTACT_TOLERANCE = 1e-3  # a contact counts once the geoms are this close [m]


class SimView:
    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot: RobotInfo):
        self.model = model
        self.data = data
        self.robot = robot
        self._subtree_cache: dict[str, np.ndarray] = {}
        self._base_home_rot = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), robot.base_home[2])
        self._base_home_pos = np.array([robot.base_home[0], robot.base_home[1], 0.0])

    # -- ids -----------------------------------------------------------------------------------

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            kinds = {
                mujoco.mjtObj.mjOBJ_BODY: self.model.nbody,
                mujoco.mjtObj.mjOBJ_SITE: self.model.nsite,
                mujoco.mjtObj.mjOBJ_JOINT: self.model.njnt,
            }
            names = [mujoco.mj_id2name(self.model, kind, k) for k in range(kinds.get(kind, 0))]
            label = kind.name.removeprefix("mjOBJ_").lower()
            raise SimError(f"unknown {label} {name!r}; valid: {', '.join(n for n in names if n)}")
        return i

    def body_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_BODY, name)

    def _qadr(self, joint: str) -> int:
        return int(self.model.jnt_qposadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, joint)])

    def _dadr(self, joint: str) -> int:
        return int(self.model.jnt_dofadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, joint)])

    @cached_property
    def _arm(self) -> dict:
        def arm(side: str) -> dict:
            a = self.robot.arms[side]
            return {"site": self._id(mujoco.mjtObj.mjOBJ_SITE, a.ee_site), "finger": self._qadr(a.gripper_joints[0])}

        return {side: arm(side) for side in self.robot.arms}

    def _arm_info(self, arm: str):
        try:
            return self.robot.arms[arm]
        except KeyError:
            raise SimError(f"unknown arm {arm!r}; valid arms: {', '.join(self.robot.arms)}") from None

    # -- time & poses ---------------------------------------------------------------------------

    @property
    def time(self) -> float:
        return float(self.data.time)

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.body_id(name)].copy()  # (3,)

    def body_rot(self, name: str) -> np.ndarray:
        return self.data.xmat[self.body_id(name)].reshape(3, 3).copy()  # (3, 3)

    def ee_pose(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """World-frame (pos (3,), rot (3, 3)) of an arm's EE site."""
        self._arm_info(arm)
        s = self._arm[arm]["site"]
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()

    def ee_pose_base(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """The EE pose in the robot-base frame: what 26-D actions are relative to."""
        return self.to_base(*self.ee_pose(arm))

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World (pos (3,), rot (3, 3)) of the robot-base frame (fixed for ``aloha``)."""
        if self.robot.base_body is None:
            return self._base_home_pos.copy(), self._base_home_rot.copy()
        return self.body_pos(self.robot.base_body), self.body_rot(self.robot.base_body)

    def to_base(self, pos_world: np.ndarray, rot_world: np.ndarray | None = None):
        """World -> base frame: a position (3,), or (pos, rot) when ``rot_world`` (3, 3) is given."""
        bp, br = self.base_pose()
        pos = br.T @ (np.asarray(pos_world, dtype=float) - bp)
        return pos if rot_world is None else (pos, br.T @ np.asarray(rot_world, dtype=float))

    def to_world(self, pos_base: np.ndarray, rot_base: np.ndarray | None = None):
        """Base -> world frame; the inverse of :meth:`to_base`."""
        bp, br = self.base_pose()
        pos = bp + br @ np.asarray(pos_base, dtype=float)
        return pos if rot_base is None else (pos, br @ np.asarray(rot_base, dtype=float))

    # -- gripper & contacts ---------------------------------------------------------------------

    def gripper_opening(self, arm: str) -> float:
        """0 = closed, 1 = fully open (from the left finger's travel)."""
        lo, hi = self._arm_info(arm).gripper_range
        q = self.data.qpos[self._arm[arm]["finger"]]
        return float(np.clip((q - lo) / (hi - lo), 0.0, 1.0))

    def subtree_mask(self, body: str) -> np.ndarray:
        """(nbody,) read-only bool mask of ``body`` and its descendants."""
        if body not in self._subtree_cache:
            root = self.body_id(body)
            mask = np.zeros(self.model.nbody, dtype=bool)
            mask[root] = True
            for b in range(root + 1, self.model.nbody):  # bodies are numbered parents-first
                mask[b] = mask[self.model.body_parentid[b]]
            mask.flags.writeable = False  # cached and shared
            self._subtree_cache[body] = mask
        return self._subtree_cache[body]

    def in_contact(self, body_a: str, body_b: str) -> bool:
        """Whether any geom in ``body_a``'s subtree touches any geom in ``body_b``'s subtree."""
        a, b = self.subtree_mask(body_a), self.subtree_mask(body_b)
        n = self.data.ncon
        if n == 0:
            return False
        con = self.data.contact
        g1, g2 = con.geom[:n, 0], con.geom[:n, 1]
        # A flex contact has geom id -1 on its flex side: indexing with it would read the last geom's body.
        close = (con.dist[:n] < CONTACT_TOLERANCE) & (g1 >= 0) & (g2 >= 0)
        b1 = self.model.geom_bodyid[np.maximum(g1, 0)]
        b2 = self.model.geom_bodyid[np.maximum(g2, 0)]
        return bool(np.any(close & ((a[b1] & b[b2]) | (a[b2] & b[b1]))))

    def is_grasped(self, arm: str, body: str) -> bool:
        """Both fingers of ``arm`` touch ``body`` (or its subtree)."""
        left, right = self._arm_info(arm).finger_bodies
        return self.in_contact(left, body) and self.in_contact(right, body)

    # -- mobile parts (zeros where the robot lacks them) -----------------------------------------

    def lift_height(self) -> float:
        if self.robot.lift_joint is None:
            return 0.0
        return float(self.data.qpos[self._qadr(self.robot.lift_joint)])

    def head_angles(self) -> np.ndarray:
        if not self.robot.head_joints:
            return np.zeros(2)
        return np.array([self.data.qpos[self._qadr(j)] for j in self.robot.head_joints])  # (2,)

    def base_velocity(self) -> np.ndarray:
        """(vx, vy) in the base frame [m/s] and yaw rate [rad/s]; joints are world-aligned slides."""
        if not self.robot.base_joints:
            return np.zeros(3)
        vx, vy, wz = (self.data.qvel[self._dadr(j)] for j in self.robot.base_joints)
        yaw = self.base_yaw()
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([c * vx + s * vy, -s * vx + c * vy, wz])  # (3,)

    def base_yaw(self) -> float:
        _, rot = self.base_pose()
        return float(np.arctan2(rot[1, 0], rot[0, 0]))

    def joint_pos(self, joint: str) -> float:
        return float(self.data.qpos[self._qadr(joint)])
