"""Action-chunk targets: one second of absolute targets, expressed relative to the CURRENT EE pose.

A :class:`Trajectory` holds one episode in absolute form — each frame's observed EE pose and the
absolute target its action commanded (reconstructed from a relative action + that frame's EE pose,
or read directly from an absolute source). The chunk at frame ``t`` is, for ``k = 0 .. H-1``,
the target of frame ``t + k`` relative to the EE pose at ``t``::

    pos_k = p_target[t+k] - p_ee[t]        R_k = R_target[t+k] @ R_ee[t].T      (sim.action_space)

Grippers, base velocity, lift and head are taken as they are. Frames past the episode end repeat
the last target and are marked invalid in the padding mask; masked DoFs are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policy.errors import PolicyError
from sim.action_space import ACTION_DIM, ARM_SLICES, ARMS, BASE_VEL, HEAD, LIFT
from sim.rotations import matrix_to_rot6d, rot6d_to_matrix


@dataclass(frozen=True)
class Trajectory:
    """One episode in absolute form; arms are indexed in :data:`sim.action_space.ARMS` order."""

    ee_pos: np.ndarray  # (T, 2, 3) observed EE positions, robot-base frame
    ee_rot: np.ndarray  # (T, 2, 3, 3) observed EE orientations
    target_pos: np.ndarray  # (T, 2, 3) absolute targets commanded at each frame
    target_rot: np.ndarray  # (T, 2, 3, 3)
    gripper: np.ndarray  # (T, 2) target opening in [0, 1]
    base_velocity: np.ndarray  # (T, 3)
    lift: np.ndarray  # (T,)
    head: np.ndarray  # (T, 2)
    dof_mask: np.ndarray  # (26,) bool

    def __post_init__(self) -> None:
        t = self.ee_pos.shape[0]
        shapes = {
            "ee_pos": (self.ee_pos, (t, 2, 3)),
            "ee_rot": (self.ee_rot, (t, 2, 3, 3)),
            "target_pos": (self.target_pos, (t, 2, 3)),
            "target_rot": (self.target_rot, (t, 2, 3, 3)),
            "gripper": (self.gripper, (t, 2)),
            "base_velocity": (self.base_velocity, (t, 3)),
            "lift": (self.lift, (t,)),
            "head": (self.head, (t, 2)),
            "dof_mask": (self.dof_mask, (ACTION_DIM,)),
        }
        bad = [f"{k} {a.shape} != {s}" for k, (a, s) in shapes.items() if a.shape != s]
        if t == 0 or bad:
            raise PolicyError(f"malformed trajectory ({t} frames): {'; '.join(bad) or 'no frames'}")

    def __len__(self) -> int:
        return self.ee_pos.shape[0]


def from_relative_actions(actions: np.ndarray, ee_pos: np.ndarray, ee_rot: np.ndarray, mask: np.ndarray) -> Trajectory:
    """Absolute targets from per-frame 26-D relative actions (T, 26) and the EE poses (T, 2, 3[, 3])."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ACTION_DIM:
        raise PolicyError(f"relative actions must be (T, {ACTION_DIM}), got {a.shape}")
    tpos, trot, grip = [], [], []
    for i, arm in enumerate(ARMS):
        pos_s, rot_s, grip_i = ARM_SLICES[arm]
        tpos.append(ee_pos[:, i] + a[:, pos_s])
        trot.append(rot6d_to_matrix(a[:, rot_s]) @ ee_rot[:, i])  # R_target = R_rel @ R_current
        grip.append(np.clip(a[:, grip_i], 0.0, 1.0))
    return Trajectory(
        ee_pos=ee_pos,
        ee_rot=ee_rot,
        target_pos=np.stack(tpos, axis=1),
        target_rot=np.stack(trot, axis=1),
        gripper=np.stack(grip, axis=1),
        base_velocity=a[:, BASE_VEL],
        lift=a[:, LIFT],
        head=a[:, HEAD],
        dof_mask=np.asarray(mask, dtype=bool),
    )


def _pack(traj: Trajectory, frames: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """(K, 26) vectors with arm slices ``pos`` (K, 2, 3) / ``rot`` (K, 2, 3, 3); the rest from ``frames``."""
    out = np.zeros((len(frames), ACTION_DIM))
    for i, arm in enumerate(ARMS):
        pos_s, rot_s, grip_i = ARM_SLICES[arm]
        out[:, pos_s] = pos[:, i]
        out[:, rot_s] = matrix_to_rot6d(rot[:, i])
        out[:, grip_i] = traj.gripper[frames, i]
    out[:, BASE_VEL] = traj.base_velocity[frames]
    out[:, LIFT] = traj.lift[frames]
    out[:, HEAD] = traj.head[frames]
    return np.where(traj.dof_mask, out, 0.0)


def action_chunk(traj: Trajectory, t: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, 26) chunk-relative targets at frame ``t`` and its (H,) validity mask (False = padding)."""
    n = len(traj)
    if not 0 <= t < n:
        raise PolicyError(f"frame {t} is outside the episode's {n} frames")
    if horizon < 1:
        raise PolicyError(f"chunk horizon must be >= 1, got {horizon}")
    steps = t + np.arange(horizon)
    frames = np.minimum(steps, n - 1)  # past the end: hold the last target
    pos = traj.target_pos[frames] - traj.ee_pos[t][None]  # (H, 2, 3)
    rot = traj.target_rot[frames] @ np.swapaxes(traj.ee_rot[t], -1, -2)[None]  # (H, 2, 3, 3)
    return _pack(traj, frames, pos, rot), steps < n


def hold_chunk(traj: Trajectory, ee_pos: np.ndarray, ee_rot: np.ndarray, horizon: int) -> np.ndarray:
    """(H, 26) rows that all hold the episode's last target, relative to the pose ``ee_pos`` (2, 3) /
    ``ee_rot`` (2, 3, 3). Past an episode's end its last chunk would not hold: that chunk is relative
    to the last frame's pose, so re-anchoring it on each new pose moves the arm by the last frame's
    tracking error at every re-plan."""
    last = np.full(horizon, len(traj) - 1)
    pos = np.broadcast_to(traj.target_pos[-1] - ee_pos, (horizon, 2, 3))
    rot = np.broadcast_to(traj.target_rot[-1] @ np.swapaxes(ee_rot, -1, -2), (horizon, 2, 3, 3))
    out = _pack(traj, last, pos, rot)
    out[:, BASE_VEL] = 0.0  # holding still: a last frame that drove the base must not keep driving it
    return out


def frame_actions(traj: Trajectory) -> np.ndarray:
    """(T, 26) each frame's own relative action (a chunk's first row, for every frame)."""
    frames = np.arange(len(traj))
    pos = traj.target_pos - traj.ee_pos
    rot = traj.target_rot @ np.swapaxes(traj.ee_rot, -1, -2)
    return _pack(traj, frames, pos, rot)


def absolute_actions(traj: Trajectory) -> np.ndarray:
    """(T, 26) absolute targets in the 26-D layout (positions and 6D orientations in the base frame).

    A robot holding still keeps these constant even while a relative action would not be zero
    (tracking error), and a constant-velocity motion changes them every frame: this is the
    representation the stationary filter compares.
    """
    return _pack(traj, np.arange(len(traj)), traj.target_pos, traj.target_rot)


def chunk_to_absolute(chunk: np.ndarray, ee_pos: np.ndarray, ee_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse for inference: (H, 26) chunk + current EE pose (2, 3) / (2, 3, 3) -> absolute
    target positions (H, 2, 3) and rotations (H, 2, 3, 3)."""
    c = np.asarray(chunk, dtype=np.float64)
    pos = np.stack([ee_pos[i] + c[:, ARM_SLICES[a][0]] for i, a in enumerate(ARMS)], axis=1)
    rot = np.stack([rot6d_to_matrix(c[:, ARM_SLICES[a][1]]) @ ee_rot[i] for i, a in enumerate(ARMS)], axis=1)
    return pos, rot
