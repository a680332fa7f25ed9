"""Package Sorting: take six packages out of a bin, turn each barcode face up, and set them in the area.

Rubric (report appendix): "per pkg: pick up, place, barcode up; 6 packages". The report gives no
per-step points, only the task's 10; each package is worth 10/6 and this sim splits it as pick up
0.5, place 0.5 and barcode up 2/3 (the barcode is the task's distinctive skill, so it weighs most).
2/3 is not a finite binary fraction, so the 18 steps sum to 10 up to float rounding (~1e-15).

Packages are 9 x 5.2 x 9 cm boxes standing in a row in a low bin on the far side; the barcode is a
texture on the body's +z face, and some packages start with it facing down. "Pick up" is a package
held and lifted out of the bin; "place" a released package resting in the area; "barcode up" a
placed package whose barcode normal is within ``BARCODE_TOL`` of vertical.

The expert moves each package top-down to its slot in the area, squared to the arm (the fingers
closing across its 5.2 cm faces, perpendicular to the arm's reach). A package lying barcode-down is
then rolled over in two quarter turns, each a regrasp: grasp it top-down, lift, turn the gripper
horizontal (which rolls the box a quarter turn about the fingers' axis, its far face coming up)
and set it down again (:mod:`sim.tasks.in_hand`). The barcode, facing down, faces away from the
arm after the first turn and up after the second.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from sim import scene
from sim.tasks import labels, objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.carry import body_origin, carry_target, ee_backward, ee_offset
from sim.tasks.in_hand import arm_azimuth, pitched_out, upright_here
from sim.tasks.primitives import (
    OPEN,
    ArmFrame,
    Grip,
    Move,
    PickPlaceParams,
    PlannedExpert,
    Ready,
    Segment,
    arm_frames,
    base_point,
    body_point,
    body_yaw_base,
    grasp_yaw,
    home_both,
    pick,
    place,
    ready_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

N_PACKAGES = 6
PKG_HALF = (0.045, 0.026, 0.045)  # the fingers close across the 5.2 cm (body y) faces
PKG_MASS = 0.08
BIN_INNER = (0.055, 0.29)
BIN_FLOOR = 0.004
BIN_WALL = 0.03
BIN_PITCH = 0.095  # open fingers reach 5.9 cm either side of a package's centre: 1 cm to the next
AREA_HALF = (0.14, 0.135)
SLOT_PITCH = 0.095
SLOT_Y = 0.068  # each arm's column of slots, either side of the area's middle
LIFT = 0.03
BARCODE_TOL = np.deg2rad(25.0)
GRIP_DEPTH = 0.025  # EE below a package's top face when the fingers close
# Grasping this far off the top face's centre, away from the arm, keeps the horizontal gripper 6 cm
# above the table when the turned package is set down (the IK does not reach lower with it horizontal).
GRIP_OFFSET = 0.015
TURN_HEIGHT = 0.14  # EE above the table while the gripper turns: the package's corners clear the table
TRANSFER = PickPlaceParams(grasp_dz=PKG_HALF[2] - GRIP_DEPTH, hover=0.12, release_dz=0.004, close_time=0.6)
CARDBOARD = ((0.72, 0.56, 0.36, 1.0), (0.66, 0.5, 0.32, 1.0), (0.78, 0.64, 0.44, 1.0))

STEP_POINTS = {"pick": 0.5, "place": 0.5, "barcode": 2.0 / 3.0}


def rest_height(view: "SimView", body: str) -> float:
    """Height of the package's centre above its lowest point, in its current orientation."""
    rot = view.body_rot(body)
    return float(np.abs(rot[2, :]) @ np.asarray(PKG_HALF))


def barcode_up(view: "SimView", body: str) -> bool:
    return float(view.body_rot(body)[2, 2]) > np.cos(BARCODE_TOL)


@register
class PackageSorting(Task):
    name = "package_sorting"
    title = "Package Sorting"
    category = "long-horizon"
    description = "Extract packages, flip barcode up, place in area"
    robots = ("aloha",)
    steps = tuple(
        RubricStep(f"{kind}_{k + 1}", STEP_POINTS[kind], f"{label} (package {k + 1})")
        for k in range(N_PACKAGES)
        for kind, label in (("pick", "pick up"), ("place", "place"), ("barcode", "barcode up"))
    )
    max_steps = 3600

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        bin_xy = np.array([0.675 + rng.uniform(-0.005, 0.005), rng.uniform(-0.005, 0.005)])
        # Between two and four packages start barcode-down, at least one on each arm's side.
        down = np.zeros(N_PACKAGES, dtype=bool)
        while not (2 <= down.sum() <= 4 and down[:3].any() and down[3:].any()):
            down = rng.random(N_PACKAGES) < 0.5
        area = np.array([0.47 + rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01)])
        return Layout(
            seed,
            {
                "bin": bin_xy.round(4).tolist(),
                # Bin places from +y (the left arm's side) to -y.
                "packages": [
                    [round(float(bin_xy[0]), 4), round(float(bin_xy[1] + y), 4)]
                    for y in (np.arange(N_PACKAGES)[::-1] - (N_PACKAGES - 1) / 2) * BIN_PITCH
                ],
                "down": [bool(d) for d in down],
                "area": area.round(4).tolist(),
                "colors": [int(c) for c in rng.integers(0, len(CARDBOARD), size=N_PACKAGES)],
                "barcodes": [int(b) for b in rng.integers(0, 2**31, size=N_PACKAGES)],
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        p = layout.params
        objects.add_tray(
            spec.worldbody,
            "bin",
            [*p["bin"], z],
            BIN_INNER,
            (0.3, 0.35, 0.45, 1.0),
            wall_height=BIN_WALL,
            floor=BIN_FLOOR,
        )
        objects.add_patch(spec.worldbody, "area", [*p["area"], z], AREA_HALF, (0.85, 0.85, 0.8, 1.0))
        hx, hy, hz = PKG_HALF
        for k, ((x, y), down) in enumerate(zip(p["packages"], p["down"])):
            name = f"package_{k + 1}"
            body = objects.add_box(
                spec.worldbody, name, [x, y, z + BIN_FLOOR + hz], PKG_HALF, CARDBOARD[p["colors"][k]], mass=PKG_MASS
            )
            if down:
                body.quat = [0.0, 1.0, 0.0, 0.0]  # turned over about body x: the barcode faces the bin's floor
            mat = labels.add_image_material(spec, f"{name}_barcode", labels.barcode_image(p["barcodes"][k]))
            labels.add_label(
                body, f"{name}/barcode", mat, [0.0, 0.0, hz + 0.0005], (hx - 0.008, hy - 0.006), up_yaw=np.pi / 2
            )

    def instruction(self, layout: Layout) -> Instruction:
        steps = []
        for k, down in enumerate(layout.params["down"]):
            steps += [
                f"Take package {k + 1} out of the bin.",
                f"Turn package {k + 1} over so its barcode faces up." if down else f"Keep package {k + 1} barcode up.",
                f"Set package {k + 1} down in the sorting area.",
            ]
        return Instruction(
            goal="Take the packages out of the bin and place them in the sorting area with their barcodes facing up.",
            steps=tuple(steps),
            paraphrases=(
                "Move all six packages from the bin to the area, barcode side up.",
                "Unload the bin into the sorting area, flipping any package whose barcode faces down.",
                "Sort the packages into the area so that every barcode can be scanned from above.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        area = [*layout.params["area"], z]
        done = set()
        for k in range(N_PACKAGES):
            name = f"package_{k + 1}"
            if predicates.lifted(view, name, z + BIN_FLOOR + PKG_HALF[2], LIFT):
                done.add(f"pick_{k + 1}")
            if predicates.placed_in(view, name, area, AREA_HALF, max_height=max(PKG_HALF) + 0.01):
                done.add(f"place_{k + 1}")
                if barcode_up(view, name):
                    done.add(f"barcode_{k + 1}")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        def plan(view: "SimView"):
            frames = arm_frames(view)
            steps = []
            for arm, k, slot in _work_order(layout):
                name = f"package_{k + 1}"
                steps.append((arm, transfer_segments(view, frames[arm], name, slot)))
                if layout.params["down"][k]:
                    steps += [(arm, quarter_turn_segments(arm, name, slot)) for _ in range(2)]
            return with_retreats([ready_both(), *steps, home_both()])

        return PlannedExpert(plan)


def slots(layout: Layout) -> dict[str, list[list[float]]]:
    """Each arm's three slots (world xy), in the order it fills them: farthest from the bin first,
    so a package is never carried low over one already placed."""
    ax, ay = layout.params["area"]
    xs = [ax - SLOT_PITCH, ax, ax + SLOT_PITCH]
    return {"left": [[x, ay + SLOT_Y] for x in xs], "right": [[x, ay - SLOT_Y] for x in xs]}


def _work_order(layout: Layout) -> list[tuple[str, int, list[float]]]:
    """(arm, package index, slot) in turn: the arms alternate, each emptying its half of the bin."""
    order = []
    sides = {"left": [2, 1, 0], "right": [3, 4, 5]}  # from the bin's middle outwards
    for i in range(3):
        for arm in ("left", "right"):
            order.append((arm, sides[arm][i], slots(layout)[arm][i]))
    return order


# --- expert pieces -----------------------------------------------------------------------------------


def transfer_segments(view: "SimView", frame: ArmFrame, body: str, slot: Sequence[float]) -> list[Segment]:
    """Top-down from the bin to ``slot`` (world xy), set down squared to the arm: fingers across the
    package's narrow faces, perpendicular to the arm's reach, so the quarter turns need no wrist twist."""
    z = scene.TABLE_HEIGHT
    target = base_point(view, [slot[0], slot[1], z + PKG_HALF[2]])

    def grasp_rot(v: "SimView") -> np.ndarray:
        closing = grasp_yaw(body_yaw_base(v, body) + np.pi / 2, frame.yaw_at(base_point(v, v.body_pos(body))), np.pi)
        return top_down_rot(closing)

    return pick(body_point(body), grasp_rot, TRANSFER) + place(target, top_down_rot(frame.yaw_at(target)), TRANSFER)


def _closing_axis_yaw(view: "SimView", body: str) -> float:
    """Base-frame yaw of the package's horizontal body axis the fingers close along (its y)."""
    _, rot = view.to_base(view.body_pos(body), view.body_rot(body))
    y = rot[:, 1]
    return float(np.arctan2(y[1], y[0]))


def quarter_turn_segments(arm: str, body: str, slot: Sequence[float]) -> list[Segment]:
    """Regrasp the package top-down and set it back on ``slot`` rolled a quarter turn: its face away
    from the arm comes up."""
    z = scene.TABLE_HEIGHT
    cache: dict[str, np.ndarray] = {}

    def grasp_at(v: "SimView") -> np.ndarray:
        centre = base_point(v, v.body_pos(body))
        out = arm_azimuth(v, arm, centre)
        top = centre + [0.0, 0.0, rest_height(v, body) - GRIP_DEPTH]
        cache["at"] = top + GRIP_OFFSET * out
        return cache["at"]

    def grasp_rot(v: "SimView") -> np.ndarray:
        # Closing along the package's y, with EE z pointing away from the arm: turning the gripper out
        # then swings EE z (and the package's far face) up.
        out = arm_azimuth(v, arm, base_point(v, v.body_pos(body)))
        closing = float(np.arctan2(out[1], out[0])) + np.pi / 2
        return top_down_rot(grasp_yaw(_closing_axis_yaw(v, body), closing, np.pi))

    def raised(v: "SimView") -> np.ndarray:
        ee, _ = v.ee_pose_base(arm)
        return np.array([ee[0], ee[1], base_point(v, [0.0, 0.0, z + TURN_HEIGHT])[2]])

    def on_slot(dz: float):
        return lambda v: np.array([slot[0], slot[1], z + rest_height(v, body) + dz])

    return [
        Move(lambda v: grasp_at(v) + [0.0, 0.0, 0.08], grasp_rot, gripper=OPEN, speed=0.3, angular_speed=1.5),
        Move(lambda v: cache["at"], None, speed=0.2, tol=0.008),
        Grip(0.0, 0.6),
        Move(raised, None, speed=0.2),
        Move(raised, lambda v: pitched_out(v, arm), speed=0.15, angular_speed=1.0, timeout=2.0),
        Move(raised, lambda v: upright_here(v, arm), speed=0.15, angular_speed=1.0, timeout=1.0),
        Move(carry_target(arm, body_origin(body), on_slot(0.03)), None, speed=0.2),
        Move(carry_target(arm, body_origin(body), on_slot(0.004)), None, speed=0.08, timeout=2.0),
        Grip(OPEN, 0.4),
        # Slide the open fingers back off the package along the gripper's axis, then rise.
        Move(ee_backward(arm, 0.07), None, speed=0.15, tol=0.015, timeout=1.0),
        Move(ee_offset(arm, (0.0, 0.0, 0.08)), None, speed=0.2),
        Ready(),
    ]
