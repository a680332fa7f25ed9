"""One recorded control tick, held in memory until its episode is saved."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RecordedFrame:
    state: np.ndarray  # (S,) float32, named by the schema's state_names
    action: np.ndarray  # (26,) float32
    joint_targets: np.ndarray  # (J,) float32
    physics_state: np.ndarray  # (P,) float64
    time: float  # simulation time in seconds
    # camera -> (H, W, 3) uint8; None until rendered, which may happen at save time from physics_state.
    images: dict[str, np.ndarray] | None = None
    # arm -> (position (3,), quaternion w, x, y, z (4,)) of the end effector in the robot-base frame.
    ee_poses: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    events: tuple[str, ...] = ()  # what happened at this tick (e.g. rubric steps scored), for logs
