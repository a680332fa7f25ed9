"""Glue between a ``sim.Env`` and the recorder: the dataset schema of an env and one observed frame."""

from __future__ import annotations

import numpy as np

from collection.annotations import RubricMark
from collection.features import DatasetSchema
from collection.frame import RecordedFrame
from sim.action_space import ACTION_DIM, ARMS
from sim.rotations import matrix_to_quat


def schema_from_env(env) -> DatasetSchema:
    return DatasetSchema(
        robot=env.robot.name,
        fps=env.fps,
        cameras=tuple(env.robot.cameras),
        image_size=env.image_size,
        state_names=tuple(env.state_names),
        joint_target_names=tuple(env.joint_target_names),
        physics_state_dim=int(env.physics_state().shape[0]),
        dof_mask=tuple(bool(b) for b in env.robot.dof_mask),
    )


def render_cameras(env) -> dict[str, np.ndarray]:
    """Every robot camera at the env's image size: camera -> (H, W, 3) uint8."""
    return {cam: env.render(cam) for cam in env.robot.cameras}


def observe(env, images: bool = True) -> RecordedFrame:
    """The env's current observation as a frame; ``action`` / ``joint_targets`` are filled after acting."""
    poses = {}
    for arm in ARMS:
        pos, rot = env.view.ee_pose_base(arm)
        poses[arm] = (pos, matrix_to_quat(rot))
    return RecordedFrame(
        state=env.state(),
        action=np.zeros(ACTION_DIM, np.float32),
        joint_targets=env.joint_targets(),
        physics_state=env.physics_state(),
        time=float(env.data.time),
        images=render_cameras(env) if images else None,
        ee_poses=poses,
    )


def rubric_marks(env) -> tuple[RubricMark, ...]:
    return tuple(RubricMark(e.key, float(e.points), int(e.frame), float(e.time)) for e in env.rubric.events)


def describe_event(event, progress: float) -> str:
    return f"{event.key} scored (+{event.points:g}) at {event.time:.2f} s; task progress {progress:.0f}%"
