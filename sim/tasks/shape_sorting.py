"""Shape Sorting: put a cube, a cylinder and a triangular prism onto the patches marked with their shapes.

Rubric (report appendix): 3 pts per correct object, 3 objects, retract (1).

All three objects share one colour and the three patches are alike but for the symbol drawn on them
(a square, a circle, a triangle), so only shape tells where an object goes. The prism lies on one of
its rectangular faces, its triangular ends upright: those two parallel ends are what a parallel
gripper pinches.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import objects
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.patch_sorting import patch_sort_expert, placed_on_patches
from sim.tasks.placement import scatter
from sim.tasks.primitives import PickPlaceParams, PlannedExpert

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

SHAPES = ("cube", "cylinder", "prism")
SYMBOLS = {"cube": "square", "cylinder": "circle", "prism": "triangle"}
LABELS = {"cube": "cube", "cylinder": "cylinder", "prism": "triangular prism"}
OBJECT_COLORS = ("red", "blue", "green", "orange", "purple")
HALF = 0.02  # half height of every object (and the cube's half side, the cylinder's radius)
PRISM_LENGTH = 0.04  # along body x, between the triangular ends
PRISM_BASE = 0.05  # width of the face it lies on (body y)
PATCH_HALF = 0.045
GRASP = PickPlaceParams(grasp_dz=0.006)
# Yaw symmetry of each grasp: the cube across either face pair, the cylinder from any side, the prism
# only across its triangular ends (body x).
SYMMETRY = {"cube": np.pi / 2, "cylinder": 0.0, "prism": np.pi}


def prism_vertices(length: float, base: float, height: float, z0: float) -> list[float]:
    """Flat (18,) vertex list of a triangular prism along x: a triangle in y-z from ``z0`` up to ``z0 + height``."""
    tri = [(-base / 2, z0), (base / 2, z0), (0.0, z0 + height)]
    return [c for x in (-length / 2, length / 2) for y, z in tri for c in (x, y, z)]


def add_meshes(spec: "mujoco.MjSpec") -> None:
    """The prism's mesh, centred on its bounding box, and the flat triangle drawn on its patch."""
    spec.add_mesh(name="shape/prism", uservert=prism_vertices(PRISM_LENGTH, PRISM_BASE, 2 * HALF, -HALF))
    # The symbol: a 2 mm thick slab with a triangular top (a prism stood on its end, x up after turning).
    spec.add_mesh(name="shape/triangle", uservert=prism_vertices(0.002, 0.05, 0.045, -0.0225))


def add_object(parent: mujoco.MjsBody, shape: str, rgba: str, xy, yaw: float) -> None:
    pos = [xy[0], xy[1], scene.TABLE_HEIGHT + HALF]
    name = f"obj_{shape}"
    if shape == "cube":
        objects.add_box(parent, name, pos, [HALF] * 3, rgba, yaw=yaw, mass=0.03)
    elif shape == "cylinder":
        objects.add_cylinder(parent, name, pos, HALF, HALF, rgba, yaw=yaw, mass=0.03)
    else:
        body = parent.add_body(name=name, pos=pos, quat=objects.yaw_quat(yaw))
        body.add_freejoint(name=f"{name}/free")
        geom = objects._geom(
            body, f"{name}/mesh", mujoco.mjtGeom.mjGEOM_MESH, [], objects.color(rgba), objects.GRIPPABLE, mass=0.03
        )
        geom.meshname = "shape/prism"
        objects._inertial(body, 0.03, [PRISM_LENGTH / 2, PRISM_BASE / 3, HALF * 2 / 3], ipos=[0, 0, -HALF / 3])


def add_marked_patch(parent: mujoco.MjsBody, shape: str, xy) -> None:
    """A pale square patch with its shape's symbol drawn on top (all visual: objects slide over it)."""
    z = scene.TABLE_HEIGHT
    body = objects.add_patch(parent, f"patch_{shape}", [xy[0], xy[1], z], [PATCH_HALF, PATCH_HALF], "white")
    dark = objects.color("black")
    top = [0.0, 0.0, 0.0011]
    if shape == "cube":
        objects._geom(
            body, f"patch_{shape}/symbol", mujoco.mjtGeom.mjGEOM_BOX, [0.02, 0.02, 0.0005], dark, None, pos=top
        )
    elif shape == "cylinder":
        objects._geom(
            body, f"patch_{shape}/symbol", mujoco.mjtGeom.mjGEOM_CYLINDER, [0.022, 0.0005], dark, None, pos=top
        )
    else:
        # The triangle mesh lies in its own y-z plane: turn it about y so the triangle lies flat on the patch.
        quat = [np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0]
        geom = objects._geom(
            body, f"patch_{shape}/symbol", mujoco.mjtGeom.mjGEOM_MESH, [], dark, None, pos=top, quat=quat
        )
        geom.meshname = "shape/triangle"


@register
class ShapeSorting(Task):
    name = "shape_sorting"
    title = "Shape Sorting"
    category = "semantic"
    description = "Sort 3 objects by shape to positions"
    robots = ("aloha", "mobile_aloha")
    steps = (
        RubricStep("place_cube", 3.0, "cube on the square mark"),
        RubricStep("place_cylinder", 3.0, "cylinder on the circle mark"),
        RubricStep("place_prism", 3.0, "triangular prism on the triangle mark"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 750

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        far, near = ws.x[1] - 0.04, ws.x[0] + 0.03
        slots = np.array([[far, -0.14], [far, 0.0], [far, 0.14]]) + rng.uniform(-0.015, 0.015, size=(3, 2))
        order = rng.permutation(len(SHAPES))
        relay = np.array([rng.uniform(near + 0.02, far - 0.12), 0.0])
        objs = scatter(rng, len(SHAPES), [near, -0.18], [far - 0.12, 0.18], min_dist=0.085, avoid=[relay])
        return Layout(
            seed,
            {
                "patches": {s: slots[order[i]].round(4).tolist() for i, s in enumerate(SHAPES)},
                "objects": {s: objs[i].round(4).tolist() for i, s in enumerate(SHAPES)},
                "yaws": {s: round(float(rng.uniform(-np.pi / 4, np.pi / 4)), 4) for s in SHAPES},
                "color": str(rng.choice(OBJECT_COLORS)),
                "relay": relay.round(4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        add_meshes(spec)
        p = layout.params
        for s in SHAPES:
            add_marked_patch(spec.worldbody, s, p["patches"][s])
            add_object(spec.worldbody, s, p["color"], p["objects"][s], p["yaws"][s])

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Sort the objects by shape onto the matching marks.",
            steps=(
                *(f"Place the {LABELS[s]} on the {SYMBOLS[s]} mark." for s in SHAPES),
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Put the cube on the square, the cylinder on the circle and the prism on the triangle.",
                "Move each object onto the patch showing its shape.",
                "Match every object to the mark of the same shape.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        targets = {f"place_{s}": (f"obj_{s}", layout.params["patches"][s]) for s in SHAPES}
        return placed_on_patches(view, targets, PATCH_HALF, 2 * HALF, scored)

    def expert(self, layout: Layout) -> PlannedExpert:
        moves = [(f"obj_{s}", layout.params["patches"][s], SYMMETRY[s]) for s in SHAPES]
        return patch_sort_expert(moves, layout.params["relay"], HALF, GRASP)
