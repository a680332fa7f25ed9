"""Turns 26-D actions (or absolute whole-body targets) into MuJoCo ctrl, once per control tick.

Arms: mink differential IK on both EE sites (FrameTasks + a light PostureTask) under joint-range,
joint-speed and collision-avoidance limits, solved with daqp. The IK integrates a *commanded*
arm configuration (as mink's examples do) that the position servos then track; every other DoF
(base, lift, head, objects) is read from the simulation and frozen in the QP, so the arms solve
for base-frame targets wherever the base and lift currently are. Base velocity goes to the base's
velocity servos, lift and head angles to their position servos, the gripper opening to both fingers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mink
import mujoco
import numpy as np

from sim import action_space as A
from sim.errors import SimError
from sim.ik_limits import LimitConfig, build_limits, clip_to_ranges
from sim.robots.robot_info import RobotInfo
from sim.view import SimView


@dataclass(frozen=True)
class ControllerConfig:
    position_cost: float = 1.0
    orientation_cost: float = 0.5
    posture_cost: float = 1e-3  # only breaks ties near singularities / out-of-reach targets
    lm_damping: float = 1e-3
    solver_damping: float = 1e-4
    limits: LimitConfig = field(default_factory=LimitConfig)


def sanitize_rot6d(r6: np.ndarray) -> np.ndarray:
    """A 6D rotation whose halves are (near) zero or parallel means 'no rotation' rather than NaN."""
    a, b = r6[:3], r6[3:]
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-6 or nb < 1e-6 or np.linalg.norm(np.cross(a / na, b / nb)) < 1e-6:
        return A.IDENTITY_ROT6D.copy()
    return r6


def check_target(target: A.WholeBodyTarget) -> None:
    """Reject targets that would put NaN into ctrl; the rotations must be (close to) rotations."""
    for arm in A.ARMS:
        if arm not in target.arms:
            raise SimError(f"target has no entry for arm {arm!r}; it needs both of {A.ARMS}")
        t = target.arms[arm]
        pos, rot = np.asarray(t.pos, dtype=float), np.asarray(t.rot, dtype=float)
        if pos.shape != (3,) or rot.shape != (3, 3):
            raise SimError(f"{arm} target: pos must be (3,) and rot (3, 3), got {pos.shape} and {rot.shape}")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rot)) and np.isfinite(t.gripper)):
            raise SimError(f"{arm} target has non-finite values")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3) or np.linalg.det(rot) < 0:
            raise SimError(f"{arm} target rotation is not a rotation matrix (R R^T != I or det < 0)")
    base_vel = np.asarray(target.base_vel, dtype=float).ravel()
    rest = np.r_[base_vel, float(target.lift), np.asarray(target.head, dtype=float).ravel()]
    if rest.shape != (6,) or not np.all(np.isfinite(rest)):
        raise SimError(f"target base_vel (3,), lift and head (2,) must be finite, got {rest}")


class Controller:
    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        robot: RobotInfo,
        fps: float,
        config: ControllerConfig = ControllerConfig(),
        view: SimView | None = None,
    ):
        self.model, self.data, self.robot, self.config = model, data, robot, config
        self.view = view or SimView(model, data, robot)
        self.dt = 1.0 / fps
        self.configuration = mink.Configuration(model)
        self._arm_q = {s: np.array([model.joint(j).qposadr[0] for j in a.joints]) for s, a in robot.arms.items()}
        self._arm_ctrl = {s: np.array([model.actuator(n).id for n in a.actuators]) for s, a in robot.arms.items()}
        self._grip_ctrl = {
            s: np.array([model.actuator(n).id for n in a.gripper_actuators]) for s, a in robot.arms.items()
        }
        self._all_arm_q = np.concatenate([self._arm_q[s] for s in A.ARMS])
        arm_dofs = {int(model.joint(j).dofadr[0]) for a in robot.arms.values() for j in a.joints}
        self._freeze = mink.DofFreezingTask(model, [d for d in range(model.nv) if d not in arm_dofs])
        self.frame_tasks = {
            s: mink.FrameTask(
                a.ee_site,
                "site",
                position_cost=config.position_cost,
                orientation_cost=config.orientation_cost,
                lm_damping=config.lm_damping,
            )
            for s, a in robot.arms.items()
        }
        self.posture = mink.PostureTask(model, cost=config.posture_cost)
        self.limits = build_limits(model, robot, config.limits)
        self._base_ctrl = np.array([model.actuator(n).id for n in robot.base_actuators], dtype=int)
        self._lift_ctrl = model.actuator(robot.lift_actuator).id if robot.lift_actuator else None
        self._head_ctrl = np.array([model.actuator(n).id for n in robot.head_actuators], dtype=int)
        self.q_cmd = np.zeros(len(self._all_arm_q))  # (12,) commanded arm joints
        self.last_ik_ms = 0.0
        self.ik_failures = 0
        self.reset()

    # -- state -------------------------------------------------------------------------------

    def reset(self, from_ctrl: bool = False) -> None:
        """Re-seed the commanded arm configuration from the sim (after reset / set_state)."""
        if from_ctrl:
            self.q_cmd = np.concatenate([self.data.ctrl[self._arm_ctrl[s]] for s in A.ARMS])
        else:
            self.q_cmd = self.data.qpos[self._all_arm_q].copy()
        home = self.data.qpos.copy()
        for s in A.ARMS:
            home[self._arm_q[s]] = self.robot.arms[s].home
        self.posture.set_target(home)

    def current_pose(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Measured EE poses in the base frame: what relative actions are applied to."""
        return {s: self.view.ee_pose_base(s) for s in A.ARMS}

    # -- commands ----------------------------------------------------------------------------

    def step(self, action: np.ndarray) -> A.WholeBodyTarget:
        """Apply one 26-D action (relative to the current EE poses); returns the absolute target used."""
        action = np.asarray(action, dtype=float)
        if action.shape != (A.ACTION_DIM,):
            raise SimError(f"action must have shape ({A.ACTION_DIM},), got {action.shape}")
        if not np.all(np.isfinite(action)):
            bad = [A.ACTION_NAMES[i] for i in np.flatnonzero(~np.isfinite(action))]
            raise SimError(f"action has non-finite values in {bad}")
        action = np.where(self.robot.dof_mask, action, 0.0)
        for s in A.ARMS:
            rot = A.ARM_SLICES[s][1]
            action[rot] = sanitize_rot6d(action[rot])
        target = A.action_to_target(action, self.current_pose())
        self.command_targets(target)
        return target

    def command_targets(self, target: A.WholeBodyTarget) -> None:
        """Absolute base-frame targets (teleop gizmos, experts): IK for the arms, servos for the rest."""
        check_target(target)
        self._solve_arms(target)
        for s in A.ARMS:
            self._command_gripper(s, target.arms[s].gripper)
        self._command_base(np.asarray(target.base_vel, dtype=float))
        if self._lift_ctrl is not None:
            self.data.ctrl[self._lift_ctrl] = np.clip(target.lift, *self.robot.lift_range)
        for k, i in enumerate(self._head_ctrl):
            self.data.ctrl[i] = np.clip(target.head[k], *self.robot.head_ranges[k])

    # -- parts -------------------------------------------------------------------------------

    def _solve_arms(self, target: A.WholeBodyTarget) -> None:
        t0 = time.perf_counter()
        q = self.data.qpos.copy()
        q[self._all_arm_q] = self.q_cmd
        self.configuration.update(clip_to_ranges(self.model, q))
        base_pos, base_rot = self.view.base_pose()
        for s in A.ARMS:
            t = target.arms[s]
            pos_w = base_pos + base_rot @ np.asarray(t.pos, dtype=float)
            rot_w = base_rot @ np.asarray(t.rot, dtype=float)
            self.frame_tasks[s].set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot_w), pos_w))
        tasks = [*self.frame_tasks.values(), self.posture]
        try:
            v = mink.solve_ik(
                self.configuration,
                tasks,
                self.dt,
                solver="daqp",
                damping=self.config.solver_damping,
                safety_break=False,
                limits=self.limits,
                constraints=[self._freeze],
            )
        except mink.NoSolutionFound:
            # An infeasible QP (e.g. starting inside a clearance margin) holds the arms this tick.
            self.ik_failures += 1
            v = np.zeros(self.model.nv)
        if not np.all(np.isfinite(v)):
            self.ik_failures += 1
            v = np.zeros(self.model.nv)
        q_new = clip_to_ranges(self.model, self.configuration.integrate(v, self.dt))
        self.q_cmd = q_new[self._all_arm_q]
        for s in A.ARMS:
            self.data.ctrl[self._arm_ctrl[s]] = q_new[self._arm_q[s]]
        self.last_ik_ms = 1e3 * (time.perf_counter() - t0)

    def _command_gripper(self, arm: str, opening: float) -> None:
        lo, hi = self.robot.arms[arm].gripper_range
        x = lo + float(np.clip(opening, 0.0, 1.0)) * (hi - lo)
        left, right = self._grip_ctrl[arm]
        self.data.ctrl[left] = x
        self.data.ctrl[right] = -x  # the right finger's slide axis mirrors the left's

    def _command_base(self, vel_base: np.ndarray) -> None:
        if not len(self._base_ctrl):
            return
        yaw = self.view.base_yaw()
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy, wz = vel_base
        # The x/y slides are world-aligned; the action's velocity is in the (turning) base frame.
        self.data.ctrl[self._base_ctrl] = [c * vx - s * vy, s * vx + c * vy, wz]
