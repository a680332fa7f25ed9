"""The operator's command: an absolute whole-body target shared by GUI callbacks and the control thread.

Targets are stored in the robot-base frame (the 26-D action's frame); the studio converts gizmo poses
from the world with ``SimView.to_base`` before they get here.
"""

from __future__ import annotations

import copy
import threading
from dataclasses import dataclass

import mujoco
import numpy as np

from app.errors import AppError
from sim.action_space import ARMS, EETarget, WholeBodyTarget


@dataclass(frozen=True)
class TeleopLimits:
    base_linear: float = 0.5  # m/s, per axis
    base_yaw: float = 1.0  # rad/s
    lift: tuple[float, float] = (0.0, 0.5)  # metres above the lowest position
    head_pan: tuple[float, float] = (-1.5, 1.5)  # rad
    head_tilt: tuple[float, float] = (-1.0, 1.0)  # rad


def quat_to_mat(wxyz: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    q = np.asarray(wxyz, dtype=float)
    mujoco.mju_quat2Mat(out, q / np.linalg.norm(q))
    return out.reshape(3, 3)


def mat_to_quat(rot: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mat2Quat(out, np.asarray(rot, dtype=float).reshape(9))
    return out


def _check_arm(arm: str) -> None:
    if arm not in ARMS:
        raise AppError(f"unknown arm {arm!r}; valid arms: {', '.join(ARMS)}")


def _finite(name: str, value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(value)):
        raise AppError(f"{name} must be finite, got {value.tolist()}")
    return value


class TeleopCommand:
    """Thread-safe holder of the commanded :class:`WholeBodyTarget` (base frame)."""

    def __init__(self, target: WholeBodyTarget, limits: TeleopLimits = TeleopLimits()) -> None:
        self._lock = threading.Lock()
        self._target = copy.deepcopy(target)
        self.limits = limits
        self._drive_expires: float | None = None
        self.version = 0  # bumps on every change; lets GUI code notice resets

    def snapshot(self) -> WholeBodyTarget:
        with self._lock:
            return copy.deepcopy(self._target)

    def replace(self, target: WholeBodyTarget) -> None:
        with self._lock:
            self._target = copy.deepcopy(target)
            self.version += 1

    def set_arm_pose(self, arm: str, pos: np.ndarray, rot: np.ndarray) -> None:
        _check_arm(arm)
        pos = _finite("position", pos).reshape(3)
        rot = _finite("rotation", rot).reshape(3, 3)
        with self._lock:
            self._target.arms[arm].pos = pos
            self._target.arms[arm].rot = rot
            self.version += 1

    def set_gripper(self, arm: str, opening: float) -> None:
        _check_arm(arm)
        opening = float(_finite("gripper opening", opening))
        with self._lock:
            self._target.arms[arm].gripper = float(np.clip(opening, 0.0, 1.0))
            self.version += 1

    def set_base_velocity(self, vx: float, vy: float, wz: float, expires_at: float | None = None) -> None:
        """Set the base velocity; with ``expires_at`` (monotonic seconds) it lapses to zero then (deadman)."""
        lim = self.limits
        vel = _finite("base velocity", np.array([vx, vy, wz]))
        vel = np.clip(
            vel, [-lim.base_linear, -lim.base_linear, -lim.base_yaw], [lim.base_linear, lim.base_linear, lim.base_yaw]
        )
        with self._lock:
            self._target.base_vel = vel
            self._drive_expires = expires_at
            self.version += 1

    def expire_drive(self, now: float) -> bool:
        """Zero a deadman velocity whose time is up; returns whether it did."""
        with self._lock:
            if self._drive_expires is None or now < self._drive_expires:
                return False
            self._target.base_vel = np.zeros(3)
            self._drive_expires = None
            self.version += 1
            return True

    def set_lift(self, height: float) -> None:
        h = float(np.clip(_finite("lift height", height), *self.limits.lift))
        with self._lock:
            self._target.lift = h
            self.version += 1

    def set_head(self, pan: float, tilt: float) -> None:
        pan = float(np.clip(_finite("head pan", pan), *self.limits.head_pan))
        tilt = float(np.clip(_finite("head tilt", tilt), *self.limits.head_tilt))
        with self._lock:
            self._target.head = np.array([pan, tilt])
            self.version += 1

    def hold(self, current: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """Safe stop: arms hold their measured poses, the base stops; grippers, lift and head keep their targets."""
        with self._lock:
            for arm in ARMS:
                pos, rot = current[arm]
                self._target.arms[arm].pos = np.array(pos, dtype=float)
                self._target.arms[arm].rot = np.array(rot, dtype=float)
            self._target.base_vel = np.zeros(3)
            self._drive_expires = None
            self.version += 1


def hold_target(
    current: dict[str, tuple[np.ndarray, np.ndarray]],
    gripper: float = 1.0,
    lift: float = 0.0,
    head: np.ndarray | None = None,
) -> WholeBodyTarget:
    """A target that keeps the robot where it is (used after reset)."""
    return WholeBodyTarget(
        arms={
            arm: EETarget(np.array(current[arm][0], dtype=float), np.array(current[arm][1], dtype=float), gripper)
            for arm in ARMS
        },
        base_vel=np.zeros(3),
        lift=float(lift),
        head=np.zeros(2) if head is None else np.asarray(head, dtype=float),
    )
