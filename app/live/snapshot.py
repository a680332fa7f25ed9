"""What the control thread publishes after every tick, for the scene, camera and status threads."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TickSnapshot:
    epoch: int  # env generation (bumps on robot/task change and on reset)
    scene_key: tuple  # (robot, task, seed): when it changes the model may differ (mirror rebuilds)
    model: Any  # the live mujoco.MjModel (read-only to consumers)
    frame: int  # ticks since the last reset
    time: float  # simulation time, seconds
    xpos: np.ndarray  # (nbody, 3) body positions, world frame
    xquat: np.ndarray  # (nbody, 4) body orientations, wxyz
    physics_state: np.ndarray  # (P,) float64, the env's full physics state
    action: np.ndarray  # (26,) the action applied this tick
    ee_world: dict[str, tuple[np.ndarray, np.ndarray]]  # arm -> (pos (3,), rot (3, 3)) in the world
    progress: float  # task progress, percent
    rubric: tuple[dict, ...]  # scored steps so far: {key, points, frame, time}
    recording: bool
    episode_frames: int  # frames recorded in the current episode (0 when idle)
