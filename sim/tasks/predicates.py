"""State predicates that rubric steps are built from: where a prop rests, what an arm holds, retracted arms.

All take a ``SimView`` and body names; positions are world-frame unless a name says otherwise.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from sim.action_space import ARMS

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView


def in_rect(point: Sequence[float], center: Sequence[float], half: Sequence[float], yaw: float = 0.0) -> bool:
    """Whether ``point``'s (x, y) lies in the rectangle of half extents ``half`` turned by ``yaw`` about z."""
    d = np.asarray(point[:2], dtype=float) - np.asarray(center[:2], dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return bool(np.all(np.abs(local) <= np.asarray(half[:2], dtype=float)))


def held_by(view: "SimView", body: str) -> str | None:
    """The arm grasping ``body``, if any."""
    for arm in ARMS:
        if view.is_grasped(arm, body):
            return arm
    return None


def lifted(view: "SimView", body: str, rest_z: float, height: float = 0.03) -> bool:
    """``body`` is held by an arm and raised at least ``height`` above its resting height."""
    return held_by(view, body) is not None and float(view.body_pos(body)[2]) > rest_z + height


def placed_in(
    view: "SimView",
    body: str,
    center: Sequence[float],
    half: Sequence[float],
    yaw: float = 0.0,
    max_height: float = 0.05,
) -> bool:
    """``body`` lies released inside a rectangular area whose surface is at ``center[2]``.

    Released and low means placed, not merely carried over the area.
    """
    pos = view.body_pos(body)
    return (
        in_rect(pos, center, half, yaw)
        and float(pos[2]) < float(center[2]) + max_height
        and held_by(view, body) is None
    )


def ee_near(view: "SimView", arm: str, point: Sequence[float], radius: float) -> bool:
    """The arm's end effector is within ``radius`` of a world ``point``."""
    pos, _ = view.ee_pose(arm)
    return float(np.linalg.norm(np.asarray(pos) - np.asarray(point))) < radius


def arms_home(view: "SimView", home_base: dict[str, np.ndarray], tol: float = 0.05) -> bool:
    """Both end effectors within ``tol`` of their home positions (robot-base frame)."""
    for arm in ARMS:
        pos, _ = view.ee_pose_base(arm)
        if float(np.linalg.norm(np.asarray(pos) - np.asarray(home_base[arm]))) > tol:
            return False
    return True


def hands_empty(view: "SimView", bodies: Iterable[str]) -> bool:
    return all(held_by(view, b) is None for b in bodies)


def retracted(view: "SimView", home_base: dict[str, np.ndarray], bodies: Iterable[str], tol: float = 0.05) -> bool:
    """The rubric's "retract": both arms back near home and holding none of the task's props."""
    return arms_home(view, home_base, tol) and hands_empty(view, bodies)


# Keyed weakly by the model: a strong key kept every env's MjModel (~12 MB) alive for the process's
# life, which an in-process eval sweep grew by per episode until it ran out of memory.
_HOME_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def home_ee_base(view: "SimView") -> dict[str, np.ndarray]:
    """Each arm's rest EE position (robot-base frame): forward kinematics of the arms' home joint angles.

    The arms are mounted on the base, so this is fixed per model; it is computed once on a scratch
    ``MjData`` and cached.
    """
    import mujoco

    model = view.model
    hit = _HOME_CACHE.get(model)
    if hit is not None:
        return hit
    scratch = mujoco.MjData(model)  # qpos0: the base at its home pose, lift and head at zero
    for info in view.robot.arms.values():
        for joint, q in zip(info.joints, info.home):
            scratch.qpos[model.joint(joint).qposadr[0]] = q
    mujoco.mj_kinematics(model, scratch)
    base_pos, base_rot = _scratch_base_pose(view, scratch)
    out = {}
    for arm in ARMS:
        site = model.site(view.robot.arms[arm].ee_site).id
        out[arm] = base_rot.T @ (scratch.site_xpos[site] - base_pos)
    _HOME_CACHE[model] = out
    return out


def _scratch_base_pose(view: "SimView", scratch) -> tuple[np.ndarray, np.ndarray]:
    if view.robot.base_body is None:
        return view.base_pose()
    body = view.model.body(view.robot.base_body).id
    return scratch.xpos[body].copy(), scratch.xmat[body].reshape(3, 3).copy()
