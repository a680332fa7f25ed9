"""Source mapping: where a LeRobot dataset keeps the things the unified 26-D schema needs.

A mapping is plain frozen data that round-trips through JSON, so a foreign dataset is brought in
by writing a small file, never code. Two action kinds exist:

``relative26``
    the dataset's action column already is the report's 26-D action (Wall Studio recordings):
    arm slices relative to the EE pose observed at the same frame (:mod:`sim.action_space`).
``absolute_ee``
    the action column holds absolute EE targets per arm (xyz + a rotation in any supported
    representation + a gripper value), plus optional base velocity, lift and head columns; they
    are converted to the 26-D relative form with 6D rotations here, never stored as Euler angles.

In both kinds the CURRENT EE pose of each arm is read from a state column (``ArmFields.state``).
Example JSON for a foreign dataset with Euler-angle poses::

    {"name": "other_lab", "action_kind": "absolute_ee",
     "cameras": {"head": "observation.images.top"},
     "state_key": "observation.eef",
     "arms": {"left": {"state":  {"key": "observation.eef", "pos": 0, "rot": 3, "rotation": "euler:xyz"},
                       "action": {"key": "action", "pos": 0, "rot": 3, "rotation": "euler:xyz",
                                  "gripper": 6, "gripper_range": [0.0, 0.08]}}}}
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from policy.errors import PolicyError
from sim.action_space import ACTION_DIM, ARMS, dof_mask
from sim.env import STATE_NAMES
from sim.rotations import quat_to_matrix, rot6d_to_matrix

ACTION_KINDS = ("relative26", "absolute_ee")
_FIXED_ROTATIONS = {"rot6d": 6, "quat_wxyz": 4, "quat_xyzw": 4, "matrix": 9}


def rotation_size(rotation: str) -> int:
    """Number of values a rotation representation takes; ``euler:<seq>`` uses scipy's sequence letters."""
    if rotation in _FIXED_ROTATIONS:
        return _FIXED_ROTATIONS[rotation]
    if rotation.startswith("euler:"):
        seq = rotation.removeprefix("euler:")
        if len(seq) == 3 and (set(seq) <= set("xyz") or set(seq) <= set("XYZ")):
            return 3
    raise PolicyError(
        f"unknown rotation {rotation!r}; valid: {', '.join(_FIXED_ROTATIONS)}, "
        "or 'euler:<seq>' with seq of x/y/z (lowercase extrinsic, uppercase intrinsic, e.g. 'euler:xyz')"
    )


def to_matrix(values: np.ndarray, rotation: str) -> np.ndarray:
    """(T, k) rotation values -> (T, 3, 3) matrices."""
    v = np.asarray(values, dtype=np.float64)
    if rotation == "rot6d":
        return rot6d_to_matrix(v)
    if rotation == "quat_wxyz":
        return np.stack([quat_to_matrix(q) for q in v]) if len(v) else np.zeros((0, 3, 3))
    if rotation == "quat_xyzw":
        return Rotation.from_quat(v).as_matrix()
    if rotation == "matrix":
        return v.reshape(-1, 3, 3)
    return Rotation.from_euler(rotation.removeprefix("euler:"), v).as_matrix()


@dataclass(frozen=True)
class PoseField:
    """One arm's EE pose inside a vector column: xyz at ``pos:pos+3``, rotation from ``rot``."""

    key: str
    pos: int
    rot: int
    rotation: str = "rot6d"
    gripper: int | None = None
    # Source values meaning (closed, open); mapped to [0, 1]. Swap them for a flipped polarity.
    gripper_range: tuple[float, float] = (0.0, 1.0)
    # Row-major 3x3 rotations bringing the source to the report's conventions (empty = identity):
    # ``frame`` maps the source base frame to x forward / y left / z up (p' = F p, R' = F R), and
    # ``tool`` re-expresses the gripper frame so the zero rotation is a forward-facing gripper with a
    # horizontal opening (R' = F R T).
    frame: tuple[float, ...] = ()
    tool: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        rotation_size(self.rotation)
        for what, m in (("frame", self.frame), ("tool", self.tool)):
            if m and (
                len(m) != 9 or not np.allclose(np.reshape(m, (3, 3)) @ np.reshape(m, (3, 3)).T, np.eye(3), atol=1e-6)
            ):
                raise PolicyError(f"{what} of {self.key!r} must be 9 numbers forming a rotation matrix (row-major)")
        if min(self.pos, self.rot) < 0 or (self.gripper is not None and self.gripper < 0):
            raise PolicyError(f"pose field indices of {self.key!r} must be >= 0")
        if self.gripper_range[0] == self.gripper_range[1]:
            raise PolicyError(f"gripper_range of {self.key!r} needs two different values, got {self.gripper_range}")

    @property
    def width(self) -> int:
        """Smallest column size that holds every index this field reads."""
        ends = [self.pos + 3, self.rot + rotation_size(self.rotation)]
        return max(ends + ([self.gripper + 1] if self.gripper is not None else []))

    def read(self, column: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(T, D) column -> positions (T, 3), rotations (T, 3, 3), gripper opening (T,) in [0, 1] or None."""
        pos = column[:, self.pos : self.pos + 3].astype(np.float64)
        rot = to_matrix(column[:, self.rot : self.rot + rotation_size(self.rotation)], self.rotation)
        if self.frame:
            f = np.reshape(self.frame, (3, 3))
            pos, rot = pos @ f.T, f @ rot
        if self.tool:
            rot = rot @ np.reshape(self.tool, (3, 3))
        if self.gripper is None:
            return pos, rot, None
        closed, opened = self.gripper_range
        grip = np.clip((column[:, self.gripper].astype(np.float64) - closed) / (opened - closed), 0.0, 1.0)
        return pos, rot, grip


@dataclass(frozen=True)
class ArmFields:
    state: PoseField  # the observed (current) EE pose
    action: PoseField | None = None  # the absolute target (absolute_ee only)


@dataclass(frozen=True)
class IndexField:
    """Some entries of a vector column, e.g. base velocity ``(vx, vy, wz)``."""

    key: str
    indices: tuple[int, ...]


@dataclass(frozen=True)
class SourceMapping:
    """How one LeRobot dataset maps to the unified schema (see the module docstring)."""

    name: str
    cameras: dict[str, str]  # model view name -> image/video feature key
    action_kind: str = "relative26"
    action_key: str = "action"
    state_key: str = "observation.state"  # proprioception given to the model
    arms: dict[str, ArmFields] = field(default_factory=dict)
    base_velocity: IndexField | None = None  # absolute_ee only: (vx, vy, wz)
    lift: IndexField | None = None
    head: IndexField | None = None
    dof_mask_key: str | None = None  # a per-frame (26,) mask column, else derived / ``dof_mask``
    dof_mask: tuple[bool, ...] | None = None
    embodiment: str | None = None  # system prompt for this source; None = the model default
    annotations: bool = True  # read meta/wall_annotations.json when present

    KINDS: ClassVar[tuple[str, ...]] = ACTION_KINDS

    def __post_init__(self) -> None:
        if not self.name:
            raise PolicyError("a source mapping needs a name")
        if self.action_kind not in ACTION_KINDS:
            raise PolicyError(f"unknown action_kind {self.action_kind!r}; valid: {', '.join(ACTION_KINDS)}")
        if not self.cameras:
            raise PolicyError(f"source {self.name!r} maps no cameras")
        bad = sorted(set(self.arms) - set(ARMS))
        if bad:
            raise PolicyError(f"source {self.name!r}: unknown arms {bad}; valid: {', '.join(ARMS)}")
        if not self.arms:
            raise PolicyError(f"source {self.name!r} maps no arm; both kinds need each arm's current EE pose")
        if self.action_kind == "absolute_ee":
            missing = [a for a, f in self.arms.items() if f.action is None]
            if missing:
                raise PolicyError(f"source {self.name!r}: absolute_ee needs an action pose for arms {missing}")
        if self.dof_mask is not None and len(self.dof_mask) != ACTION_DIM:
            raise PolicyError(f"dof_mask of {self.name!r} must have {ACTION_DIM} entries, got {len(self.dof_mask)}")

    def static_dof_mask(self) -> np.ndarray:
        """(26,) bool mask when no per-frame column is mapped: explicit, or what the mapping provides."""
        if self.dof_mask is not None:
            return np.asarray(self.dof_mask, dtype=bool)
        mask = dof_mask(self.base_velocity is not None, self.lift is not None, self.head is not None)
        if self.action_kind == "relative26":
            mask[:] = True  # the action column carries all 26 dims; only a mask column can narrow it
        for arm in ARMS:
            if arm not in self.arms:
                start = 0 if arm == "left" else 10
                mask[start : start + 10] = False
        return mask

    # -- JSON -----------------------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SourceMapping:
        try:
            known = {f for f in cls.__dataclass_fields__}
            unknown = sorted(set(d) - known)
            if unknown:
                raise PolicyError(f"unknown mapping keys {unknown}; valid: {', '.join(sorted(known))}")
            arms = {arm: _arm_fields(v) for arm, v in d.get("arms", {}).items()}
            return cls(
                **{k: v for k, v in d.items() if k not in ("arms", "base_velocity", "lift", "head", "dof_mask")},
                arms=arms,
                base_velocity=_index_field(d.get("base_velocity")),
                lift=_index_field(d.get("lift")),
                head=_index_field(d.get("head")),
                dof_mask=None if d.get("dof_mask") is None else tuple(bool(b) for b in d["dof_mask"]),
            )
        except (TypeError, KeyError, AttributeError) as e:
            raise PolicyError(f"malformed source mapping ({type(e).__name__}: {e})") from None

    @classmethod
    def load(cls, path: str | Path) -> SourceMapping:
        path = Path(path)
        try:
            return cls.from_json(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as e:
            raise PolicyError(f"cannot read source mapping {path}: {e}") from None


def _pose_field(d: dict | None) -> PoseField | None:
    if d is None:
        return None
    d = dict(d)
    for key in ("gripper_range", "frame", "tool"):
        if key in d:
            d[key] = tuple(float(x) for x in d[key])
    return PoseField(**d)


def _arm_fields(d: dict) -> ArmFields:
    return ArmFields(state=_pose_field(d["state"]), action=_pose_field(d.get("action")))


def _index_field(d: dict | None) -> IndexField | None:
    return None if d is None else IndexField(str(d["key"]), tuple(int(i) for i in d["indices"]))


def wall_studio_mapping(name: str, cameras: tuple[str, ...] = ("head", "left_wrist", "right_wrist")) -> SourceMapping:
    """The mapping of a Wall Studio recording: its ``action`` is already the 26-D relative action."""
    from collection.features import DOF_MASK, image_key

    def ee(arm: str) -> ArmFields:
        return ArmFields(
            state=PoseField(
                "observation.state", STATE_NAMES.index(f"{arm}_ee_x"), STATE_NAMES.index(f"{arm}_ee_r0"), "rot6d"
            )
        )

    return SourceMapping(
        name=name,
        cameras={cam: image_key(cam) for cam in cameras},
        arms={arm: ee(arm) for arm in ARMS},
        dof_mask_key=DOF_MASK,
    )
