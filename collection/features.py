"""What a Wall Studio dataset holds: one frozen schema, its LeRobot feature dict, and the resume check.

Feature keys (``H, W`` = image size, ``S`` = state size, ``J`` = joint targets, ``P`` = physics state)::

    observation.images.<camera>   video   (H, W, 3)  one per robot camera (head, left_wrist, right_wrist)
    observation.state             float32 (S,)       joint positions, grippers, EE poses, base/lift/head
    observation.physics_state     float64 (P,)       full MuJoCo state; rendering is a function of it
    observation.dof_mask          float32 (26,)      1 where the robot actuates that action dimension
    action                        float32 (26,)      the report's 26-D action (names = ACTION_NAMES)
    action.joint_targets          float32 (J,)       raw joint position targets sent to the actuators

The task string per frame is the episode's goal instruction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from collection.errors import CollectionError
from collection.names import check_name
from sim.action_space import ACTION_DIM, ACTION_NAMES

IMAGE_PREFIX = "observation.images."
STATE = "observation.state"
PHYSICS_STATE = "observation.physics_state"
DOF_MASK = "observation.dof_mask"
ACTION = "action"
JOINT_TARGETS = "action.joint_targets"


def image_key(camera: str) -> str:
    return IMAGE_PREFIX + camera


def physics_state_names(dim: int) -> list[str]:
    return [f"mjstate_{i}" for i in range(dim)]


@dataclass(frozen=True)
class DatasetSchema:
    """Everything that must agree between a dataset on disk and the recorder appending to it."""

    robot: str
    fps: int
    cameras: tuple[str, ...]
    image_size: tuple[int, int]  # (height, width)
    state_names: tuple[str, ...]
    joint_target_names: tuple[str, ...]
    physics_state_dim: int
    dof_mask: tuple[bool, ...] = (True,) * ACTION_DIM  # per robot; not compared on resume (the robot is)

    def __post_init__(self) -> None:
        check_name(self.robot, "robot name")
        if not isinstance(self.fps, int) or self.fps <= 0:
            raise CollectionError(f"fps must be a positive integer, got {self.fps!r}")
        if not self.cameras:
            raise CollectionError("a dataset needs at least one camera")
        for cam in self.cameras:
            check_name(cam, "camera name")
        if len(set(self.cameras)) != len(self.cameras):
            raise CollectionError(f"camera names repeat: {list(self.cameras)}")
        h, w = self.image_size
        if h <= 0 or w <= 0:
            raise CollectionError(f"image size must be positive (height, width), got {self.image_size}")
        if len(self.dof_mask) != ACTION_DIM:
            raise CollectionError(f"dof_mask must have {ACTION_DIM} entries, got {len(self.dof_mask)}")
        if not self.state_names or not self.joint_target_names or self.physics_state_dim <= 0:
            raise CollectionError("state names, joint target names and physics state size must be non-empty")

    @property
    def image_keys(self) -> tuple[str, ...]:
        return tuple(image_key(c) for c in self.cameras)

    def features(self) -> dict[str, dict]:
        """The LeRobot v3 feature dict for ``LeRobotDataset.create``."""
        h, w = self.image_size
        feats: dict[str, dict] = {
            image_key(cam): {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
            for cam in self.cameras
        }
        feats[STATE] = _vector("float32", self.state_names)
        feats[PHYSICS_STATE] = _vector("float64", physics_state_names(self.physics_state_dim))
        feats[DOF_MASK] = _vector("float32", ACTION_NAMES)
        feats[ACTION] = _vector("float32", ACTION_NAMES)
        feats[JOINT_TARGETS] = _vector("float32", self.joint_target_names)
        return feats

    def dof_mask_array(self) -> np.ndarray:
        return np.asarray(self.dof_mask, dtype=np.float32)  # (26,)

    def mismatches(self, info: dict) -> list[str]:
        """Human-readable differences between this schema and a dataset's ``meta/info.json``."""
        problems = []
        if info.get("robot_type") != self.robot:
            problems.append(f"robot: dataset has {info.get('robot_type')!r}, recorder has {self.robot!r}")
        if info.get("fps") != self.fps:
            problems.append(f"fps: dataset has {info.get('fps')}, recorder has {self.fps}")
        have = info.get("features", {})
        disk_cams = sorted(k[len(IMAGE_PREFIX) :] for k in have if k.startswith(IMAGE_PREFIX))
        if disk_cams != sorted(self.cameras):
            problems.append(f"cameras: dataset has {disk_cams}, recorder has {sorted(self.cameras)}")
        for key, want in self.features().items():
            got = have.get(key)
            if got is None:
                if not key.startswith(IMAGE_PREFIX):
                    problems.append(f"feature {key!r} is missing from the dataset")
                continue
            if tuple(got["shape"]) != tuple(want["shape"]) or got["dtype"] != want["dtype"]:
                problems.append(
                    f"feature {key!r}: dataset has {got['dtype']}{list(got['shape'])}, "
                    f"recorder has {want['dtype']}{list(want['shape'])}"
                )
            elif got.get("names") != list(want["names"]) and not key.startswith(IMAGE_PREFIX):
                problems.append(f"feature {key!r}: dimension names differ")
        return problems


def _vector(dtype: str, names) -> dict:
    names = list(names)
    return {"dtype": dtype, "shape": (len(names),), "names": names}
