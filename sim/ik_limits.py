"""The limits the IK respects: joint ranges, joint speeds, and clearance between arms and fixtures."""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from sim.robots.robot_info import RobotInfo


@dataclass(frozen=True)
class LimitConfig:
    arm_speed: float = 3.0  # [rad/s], shoulder to elbow (ViperX servos top out near 3.1)
    wrist_speed: float = 4.5  # [rad/s]
    gripper_clearance: float = 0.005  # [m] gripper & fingers to fixtures: grasps happen near table tops
    link_clearance: float = 0.015  # [m] forearm & wrist to fixtures and between the arms (servo lag eats some)
    detection_distance: float = 0.04  # [m] pairs farther apart than this cost nothing


def _collidable(model: mujoco.MjModel, geoms: list[int]) -> list[int]:
    return [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]]


def body_geoms(model: mujoco.MjModel, bodies: tuple[str, ...]) -> list[int]:
    ids = {model.body(b).id for b in bodies}
    return _collidable(model, [g for g in range(model.ngeom) if model.geom_bodyid[g] in ids])


def fixture_geoms(model: mujoco.MjModel) -> list[int]:
    """Geoms welded to the world (tables, shelves, the floor): tasks' fixtures are found this way."""
    return _collidable(model, [g for g in range(model.ngeom) if model.body_weldid[model.geom_bodyid[g]] == 0])


def robot_frame_geoms(model: mujoco.MjModel, robot: RobotInfo) -> list[int]:
    """The mobile base's own chassis and masts (not its moving lift or head)."""
    if robot.base_body is None:
        return []
    return body_geoms(model, (robot.base_body,))


def collision_limits(model: mujoco.MjModel, robot: RobotInfo, cfg: LimitConfig) -> list[mink.CollisionAvoidanceLimit]:
    """Arm vs arm, and arm vs fixtures (tables, shelves, floor, the mobile base's own frame)."""

    def split(side: str) -> tuple[list[int], list[int]]:
        arm = robot.arms[side]
        hand = set(arm.finger_bodies) | {b for b in arm.collision_bodies if b.endswith("gripper_link")}
        return (
            body_geoms(model, tuple(b for b in arm.collision_bodies if b in hand)),
            body_geoms(model, tuple(b for b in arm.collision_bodies if b not in hand)),
        )

    (lh, ll), (rh, rl) = split("left"), split("right")
    obstacles = fixture_geoms(model) + robot_frame_geoms(model, robot)

    def limit(pairs, clearance: float) -> mink.CollisionAvoidanceLimit:
        return mink.CollisionAvoidanceLimit(
            model,
            geom_pairs=pairs,
            minimum_distance_from_collisions=clearance,
            collision_detection_distance=clearance + cfg.detection_distance,
        )

    return [
        limit([(lh + ll, rh + rl)], cfg.link_clearance),
        limit([(ll + rl, obstacles)], cfg.link_clearance),
        limit([(lh + rh, obstacles)], cfg.gripper_clearance),
    ]


def velocity_limit(model: mujoco.MjModel, robot: RobotInfo, cfg: LimitConfig) -> mink.VelocityLimit:
    speeds = {}
    for arm in robot.arms.values():
        for j in arm.joints:
            speeds[j] = cfg.wrist_speed if ("wrist" in j or "forearm" in j) else cfg.arm_speed
    return mink.VelocityLimit(model, speeds)


def build_limits(model: mujoco.MjModel, robot: RobotInfo, cfg: LimitConfig) -> list[mink.Limit]:
    return [mink.ConfigurationLimit(model), velocity_limit(model, robot, cfg), *collision_limits(model, robot, cfg)]


_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def clip_to_ranges(model: mujoco.MjModel, q: np.ndarray, inset: float = 1e-5) -> np.ndarray:
    """(nq,) with every limited hinge/slide joint clipped ``inset`` inside its range.

    Contacts push joints past their ranges, which makes the QP infeasible; a joint resting exactly on
    its bound (an open gripper) makes daqp report infeasibility too, hence the small inset.
    """
    q = q.copy()
    for j in range(model.njnt):
        if model.jnt_limited[j] and int(model.jnt_type[j]) in _SCALAR_JOINTS:
            a = model.jnt_qposadr[j]
            lo, hi = model.jnt_range[j]
            q[a] = np.clip(q[a], lo + inset, hi - inset)
    return q
