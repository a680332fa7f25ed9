"""Pouring hands: a horizontal side grasp, and a segment that turns the hand (and what it holds) about a point.

A person pours by keeping the spout over the cup while tipping the kettle, so the stream lands in
the same spot from first drop to last. :class:`TiltAbout` does that with the arm's setpoint: the
rotation is about a world-fixed axis through a pivot (the spout), and the EE position swings around
the pivot with it, so a held rigid body turns about that point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Union

import numpy as np

from sim.rotations import axis_angle_to_matrix
from sim.tasks.primitives import Segment

if TYPE_CHECKING:  # pragma: no cover
    from sim.tasks.primitives import ArmContext
    from sim.view import SimView

VecSpec = Union[np.ndarray, Callable[["SimView"], np.ndarray]]


def _resolve(spec, view: "SimView") -> np.ndarray:
    return np.asarray(spec(view) if callable(spec) else spec, dtype=float)


@dataclass
class TiltAbout(Segment):
    """Turn the setpoint by ``angle`` (rad) about ``axis`` through ``pivot`` (both base frame), then hold.

    ``pivot`` and ``axis`` may be callables of the view, resolved when the segment starts. The turn
    eases in and out at up to ``angular_speed``, while the pivot itself moves by ``shift`` (base
    frame) in step with it; ``hold`` seconds of stillness follow.
    """

    pivot: VecSpec
    axis: VecSpec
    angle: float
    angular_speed: float = 0.8  # rad/s
    hold: float = 0.0
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def start(self, ctx: "ArmContext") -> None:
        super().start(ctx)
        self._p0 = ctx.sp.pos.copy()
        self._r0 = ctx.sp.rot.copy()
        self._pivot = _resolve(self.pivot, ctx.view)
        axis = _resolve(self.axis, ctx.view)
        self._axis = axis / np.linalg.norm(axis)
        # Smoothstep peaks at 1.5x its mean speed.
        self._duration = max(1.5 * abs(self.angle) / self.angular_speed, 1e-6)

    def tick(self, ctx: "ArmContext") -> bool:
        elapsed = float(ctx.view.time) - self.t0
        s = min(1.0, elapsed / self._duration)
        s = s * s * (3 - 2 * s)
        turn = axis_angle_to_matrix(self._axis, s * self.angle)
        ctx.sp.rot = turn @ self._r0
        ctx.sp.pos = self._pivot + s * np.asarray(self.shift) + turn @ (self._p0 - self._pivot)
        return elapsed >= self._duration + self.hold


def side_grasp_rot(approach: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(3, 3) horizontal EE orientation (base frame) approaching along ``approach``, fingers closing horizontally.

    The gripper is symmetric, so its z axis may point up or down; of the two, the one whose finger
    axis is nearer ``reference``'s (the arm's current orientation) keeps the wrist from rolling half a
    turn to get there, which would leave the forearm roll and wrist rotate at their limits.
    """
    u = np.asarray(approach, dtype=float).copy()
    u[2] = 0.0
    u /= np.linalg.norm(u)
    up = np.array([0.0, 0.0, 1.0])
    rot = np.column_stack([u, np.cross(up, u), up])
    if rot[:, 1] @ np.asarray(reference, dtype=float)[:, 1] < 0:
        rot = np.column_stack([u, -rot[:, 1], -up])
    return rot
