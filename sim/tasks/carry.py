"""EE targets that carry a grasped body so that a reference point on it lands on a goal.

The object sits in the hand wherever the grasp left it, so the expert measures the object's actual
offset from the EE when a carry segment starts and moves the EE by the object's remaining error,
instead of assuming a nominal grasp.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from sim.tasks.primitives import base_point

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

WorldPoint = Callable[["SimView"], np.ndarray]  # (3,) world point from the current state


def carry_target(
    arm: str, ref: WorldPoint, goal: WorldPoint, offset: Sequence[float] = (0.0, 0.0, 0.0)
) -> Callable[["SimView"], np.ndarray]:
    """Target callable: where ``arm``'s EE goes (base frame) so that ``ref`` reaches ``goal + offset`` (world)."""

    def fn(view: "SimView") -> np.ndarray:
        ee, _ = view.ee_pose_base(arm)
        goal_b = base_point(view, np.asarray(goal(view), dtype=float) + np.asarray(offset, dtype=float))
        return np.asarray(ee, dtype=float) + goal_b - base_point(view, ref(view))

    return fn


def body_origin(body: str) -> WorldPoint:
    return lambda view: view.body_pos(body)


def site_pos(site: str) -> WorldPoint:
    return lambda view: view.data.site(site).xpos.copy()


def ee_offset(arm: str, delta_base: Sequence[float]) -> Callable[["SimView"], np.ndarray]:
    """Target callable: the EE's current position moved by ``delta_base`` (base frame)."""
    return lambda view: np.asarray(view.ee_pose_base(arm)[0], dtype=float) + np.asarray(delta_base, dtype=float)


def ee_backward(arm: str, distance: float) -> Callable[["SimView"], np.ndarray]:
    """Target callable: the EE moved ``distance`` back along its horizontal approach direction."""

    def fn(view: "SimView") -> np.ndarray:
        ee, rot = view.ee_pose_base(arm)
        back = -np.asarray(rot[:, 0], dtype=float) * np.array([1.0, 1.0, 0.0])
        n = np.linalg.norm(back)
        return np.asarray(ee, dtype=float) + (back / n * distance if n > 1e-6 else 0.0)

    return fn
