"""Rope Tightening (bimanual): take a slack rope lying on the table by both ends and pull it taut.

Rubric (report appendix): "each hand approaches (2), grasp rope (4), pull taut (2)". Read so that it
sums to 10, "each hand approaches (2)" is 2 points per hand: left approach (2), right approach (2),
grasp rope (4: both hands holding it), pull taut (2).

"Approach" is that hand's end effector within :data:`APPROACH_RADIUS` of the rope; "grasp rope"
both fingers of both hands touching the rope; "pull taut" both hands still holding it and the rope
between them straight: the held points at least :data:`TAUT` of the rope's length between them apart.

The rope is a MuJoCo 1D flex (:mod:`sim.tasks.rope`): 22 vertices on inextensible edges, laid on
the table in a seeded U or S curve.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.action_space import ARMS
from sim.tasks import rope
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Segment,
    Wait,
    arm_frames,
    base_point,
    grasp_yaw,
    home_both,
    pick,
    ready_both,
    top_down_rot,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

N_VERTICES = 22
LENGTH = 0.42
RADIUS = 0.009
MASS = 0.06
APPROACH_RADIUS = 0.05
TAUT = 0.95
GRASP_INDEX = 1  # each hand takes the rope one vertex in from its end
PULL_HEIGHT = 0.08  # hands this far above the table while pulling
PULL_SHARE = 1.03  # hands this share of the rope's length between their vertices apart: a little tension
# Fingertips 6 mm above the table, straddling the rope's middle.
GRASP = PickPlaceParams(grasp_dz=0.011, hover=0.06, close_time=0.6)


def _curve(amplitude: float, waves: int, chord: float, n: int = 400) -> np.ndarray:
    """(n, 2) a sine arc across ``chord`` (along y) with ``waves`` half waves of ``amplitude`` (along x)."""
    t = np.linspace(0.0, 1.0, n)
    x = amplitude * np.sin(waves * np.pi * t)
    return np.c_[x - (amplitude / 2 if waves == 1 else 0.0), chord * (t - 0.5)]  # a U is centred on its bulge


def _arc_length(pts: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def rope_points(amplitude: float, waves: int, centre, yaw: float) -> np.ndarray:
    """(N_VERTICES, 2) world xy of a slack rope of :data:`LENGTH`: the chord is solved so the curve has that length."""
    lo, hi = 0.0, LENGTH
    for _ in range(50):  # bisection: the arc length grows with the chord
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _arc_length(_curve(amplitude, waves, mid)) < LENGTH else (lo, mid)
    dense = _curve(amplitude, waves, (lo + hi) / 2)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    at = np.linspace(0.0, s[-1], N_VERTICES)
    pts = np.c_[np.interp(at, s, dense[:, 0]), np.interp(at, s, dense[:, 1])]  # equal spacing along the rope
    c, si = np.cos(yaw), np.sin(yaw)
    return pts @ np.array([[c, si], [-si, c]]) + np.asarray(centre)


def straightness(view: "SimView") -> float:
    """Distance between the vertices nearest the two hands over the rope's length between them (1: straight)."""
    verts = rope.vertices(view, "rope")
    held = sorted(int(np.argmin(np.linalg.norm(verts - view.ee_pose(arm)[0], axis=1))) for arm in ARMS)
    path = float(np.sum(np.linalg.norm(np.diff(verts[held[0] : held[1] + 1], axis=0), axis=1)))
    return float(np.linalg.norm(verts[held[1]] - verts[held[0]])) / path if path > 0 else 0.0


def holding(view: "SimView", arm: str) -> bool:
    return rope.gripped(view, "rope", arm)


@register
class RopeTightening(Task):
    name = "rope_tightening"
    title = "Rope Tightening"
    category = "deformable"
    description = "Bimanual: grasp slack rope and pull taut"
    robots = ("aloha",)
    steps = (
        RubricStep("approach_left", 2.0, "left hand approaches"),
        RubricStep("approach_right", 2.0, "right hand approaches"),
        RubricStep("grasp", 4.0, "grasp rope"),
        RubricStep("taut", 2.0, "pull taut"),
    )
    max_steps = 500

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        waves = int(rng.choice([1, 2]))  # a U or an S
        # Slack: the ends start 45-75 % of the rope's length apart.
        amplitude = float(rng.uniform(0.13, 0.16) if waves == 1 else rng.uniform(0.07, 0.09))
        amplitude *= float(rng.choice([-1.0, 1.0]))
        centre = [rng.uniform(0.45, 0.55), rng.uniform(-0.03, 0.03)]
        pts = rope_points(amplitude, waves, centre, float(rng.uniform(-0.2, 0.2)))
        return Layout(seed, {"waves": waves, "amplitude": round(amplitude, 4), "points": pts.round(4).tolist()})

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        xy = np.asarray(layout.params["points"])
        pts = np.c_[xy, np.full(len(xy), scene.TABLE_HEIGHT + RADIUS + 0.0005)]
        rope.add_rope(spec, "rope", pts, RADIUS, MASS, (0.85, 0.55, 0.2, 1.0))

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Grasp the rope with both hands and pull it taut.",
            steps=(
                "Move the left hand to the rope.",
                "Move the right hand to the rope.",
                "Grasp the rope near its ends, one end in each hand.",
                "Pull the ends apart until the rope is straight and taut.",
            ),
            paraphrases=(
                "Take both ends of the slack rope and stretch it tight.",
                "With one hand at each end, pull the rope straight.",
                "Tighten the rope by pulling its two ends apart.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        done: set[str] = set()
        verts = rope.vertices(view, "rope")
        for arm in ARMS:
            ee, _ = view.ee_pose(arm)
            if float(np.min(np.linalg.norm(verts - ee, axis=1))) < APPROACH_RADIUS:
                done.add(f"approach_{arm}")
        both = all(holding(view, arm) for arm in ARMS)
        if both:
            done.add("grasp")
            if straightness(view) >= TAUT:
                done.add("taut")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            ends = grasp_vertices(view)
            grasps = {arm: grasp_segments(frames[arm], ends[arm]) for arm in ARMS}
            return [ready_both(), grasps, pull_segments(view), release_segments(), home_both()]

        return PlannedExpert(plan)


# --- expert pieces -----------------------------------------------------------------------------------


def grasp_vertices(view: "SimView") -> dict[str, int]:
    """Which vertex each hand takes: the one near the end on its own side of the table (left is +y)."""
    verts = rope.vertices(view, "rope")
    first, last = GRASP_INDEX, len(verts) - 1 - GRASP_INDEX
    if verts[first, 1] > verts[last, 1]:
        return {"left": first, "right": last}
    return {"left": last, "right": first}


def grasp_segments(frame: ArmFrame, k: int) -> list[Segment]:
    """Top-down pinch across the rope at vertex ``k``, then lift that end a little."""

    def at(v: "SimView") -> np.ndarray:
        return base_point(v, rope.vertices(v, "rope")[k])

    def rot(v: "SimView") -> np.ndarray:
        verts = rope.vertices(v, "rope")
        tangent = verts[min(k + 1, len(verts) - 1)] - verts[max(k - 1, 0)]
        across = float(np.arctan2(tangent[1], tangent[0])) + np.pi / 2
        return top_down_rot(grasp_yaw(across, frame.yaw_at(at(v)), np.pi))

    return [
        Move(lambda v: at(v) + [0.0, 0.0, 0.12], rot, gripper=OPEN, speed=0.35, angular_speed=1.5),
        *pick(at, None, GRASP),
    ]


def pull_segments(view: "SimView") -> dict[str, list[Segment]]:
    """Both hands apart along the line between them, until :data:`PULL_SHARE` of the rope spans them."""
    span: dict[str, np.ndarray] = {}

    def target(arm: str):
        def fn(v: "SimView") -> np.ndarray:
            if "mid" not in span:
                left, right = (np.asarray(v.ee_pose_base(a)[0], dtype=float) for a in ARMS)
                axis = left - right
                axis[2] = 0.0
                span["axis"] = axis / np.linalg.norm(axis)
                span["mid"] = (left + right) / 2
                span["mid"][2] = base_point(v, [0.0, 0.0, scene.TABLE_HEIGHT + PULL_HEIGHT])[2]
            between = LENGTH * (1.0 - 2.0 * GRASP_INDEX / (N_VERTICES - 1))  # rope length between the hands
            half = PULL_SHARE * between / 2 * (1.0 if arm == "left" else -1.0)
            return span["mid"] + half * span["axis"]

        return fn

    return {arm: [Move(target(arm), None, speed=0.08, tol=0.01, timeout=2.0), Wait(timeout=1.0)] for arm in ARMS}


def release_segments() -> dict[str, list[Segment]]:
    return {arm: [Grip(OPEN, 0.4)] for arm in ARMS}
