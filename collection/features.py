"""What a Wall Studio dataset holds: one frozen schema, its LeRobot feature dict, and the resume check.

Feature keys (``H, W`` = image size, ``S`` = state size, ``J`` = joint targets, ``P`` = physics state)::

    observation.images.<camera>   video   (H, W, 3)  one per robot camera (head, left_wrist, right_wrist)
    observation.state             float32 (S,)       joint positions, grippers, EE poses, base/lift/head
    action                        float32 (26,)      the report's 26-D action (names = ACTION_NAMES)
    physics_state                 float64 (P,)       full MuJoCo state; rendering is a function of it
    dof_mask                      float32 (26,)      1 where the robot actuates that action dimension
    joint_targets                 float32 (J,)       raw joint position targets sent to the actuators

The task string per frame is the episode's goal instruction.

Only the first three are policy features. ``lerobot.datasets.utils.dataset_to_policy_features``
makes every ``observation.*`` key a policy input (STATE, or ENV for ``observation.environment_state``)
and every ``action*`` key a policy output, and skips the rest; so the privileged physics state, the
mask and the raw actuator targets live outside those prefixes. Datasets written before that
(``observation.physics_state``, ``observation.dof_mask``, ``action.joint_targets``) still open,
resume in their own layout and read through :func:`keys_of`.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass

import numpy as np

from collection.errors import CollectionError
from collection.names import check_name
from sim.action_space import ACTION_DIM, ACTION_NAMES

IMAGE_PREFIX = "observation.images."
STATE = "observation.state"
ACTION = "action"
PHYSICS_STATE = "physics_state"
DOF_MASK = "dof_mask"
JOINT_TARGETS = "joint_targets"


@dataclass(frozen=True)
class FeatureKeys:
    """Where a dataset keeps the three recorded vectors that are not policy features."""

    physics_state: str
    dof_mask: str
    joint_targets: str


CURRENT_KEYS = FeatureKeys(PHYSICS_STATE, DOF_MASK, JOINT_TARGETS)
# The layout of datasets recorded before the rename (lerobot read all three as policy features).
LEGACY_KEYS = FeatureKeys("observation.physics_state", "observation.dof_mask", "action.joint_targets")


def keys_of(features: dict) -> FeatureKeys:
    """The layout of a dataset's feature dict (``meta/info.json["features"]`` or ``meta.features``)."""
    return LEGACY_KEYS if LEGACY_KEYS.physics_state in features else CURRENT_KEYS


def resolve_key(key: str, features: dict) -> str:
    """``key`` as a dataset of either layout names it: a current key the dataset lacks maps to its
    legacy name when the dataset has that one; any other key is returned unchanged."""
    if key in features:
        return key
    for current, legacy in zip(astuple(CURRENT_KEYS), astuple(LEGACY_KEYS), strict=True):
        if key == current and legacy in features:
            return legacy
    return key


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

    def features(self, keys: FeatureKeys = CURRENT_KEYS) -> dict[str, dict]:
        """The LeRobot v3 feature dict for ``LeRobotDataset.create`` (``keys``: the dataset's layout)."""
        h, w = self.image_size
        feats: dict[str, dict] = {
            image_key(cam): {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
            for cam in self.cameras
        }
        feats[STATE] = _vector("float32", self.state_names)
        feats[ACTION] = _vector("float32", ACTION_NAMES)
        feats[keys.physics_state] = _vector("float64", physics_state_names(self.physics_state_dim))
        feats[keys.dof_mask] = _vector("float32", ACTION_NAMES)
        feats[keys.joint_targets] = _vector("float32", self.joint_target_names)
        return feats

    @classmethod
    def from_info(cls, info: dict, dof_mask=None) -> DatasetSchema:
        """The schema a dataset on disk was recorded with, from its ``meta/info.json`` (either layout).

        ``dof_mask`` (the robot's, per action dimension) is not in ``info.json``; default: all on.
        """
        feats = info.get("features", {})
        keys = keys_of(feats)
        try:
            cams = tuple(k[len(IMAGE_PREFIX) :] for k in feats if k.startswith(IMAGE_PREFIX))
            h, w = feats[image_key(cams[0])]["shape"][:2] if cams else (0, 0)
            return cls(
                robot=str(info.get("robot_type")),
                fps=int(info["fps"]),
                cameras=cams,
                image_size=(int(h), int(w)),
                state_names=tuple(feats[STATE]["names"]),
                joint_target_names=tuple(feats[keys.joint_targets]["names"]),
                physics_state_dim=int(feats[keys.physics_state]["shape"][0]),
                dof_mask=(True,) * ACTION_DIM if dof_mask is None else tuple(bool(b) for b in dof_mask),
            )
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise CollectionError(
                f"meta/info.json does not describe a Wall Studio dataset ({type(e).__name__}: {e})"
            ) from None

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
        for key, want in self.features(keys_of(have)).items():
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
