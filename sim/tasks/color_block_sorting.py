"""Color Block Sorting: place a red, a green and a blue block onto the patch of the same colour.

Rubric (report appendix): 3 pts per correct block, 3 blocks, retract (1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import objects
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.patch_sorting import patch_sort_expert, placed_on_patches
from sim.tasks.placement import scatter
from sim.tasks.primitives import PickPlaceParams, PlannedExpert

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

COLORS = ("red", "green", "blue")
BLOCK_HALF = 0.018
PATCH_HALF = 0.045
GRASP = PickPlaceParams(grasp_dz=0.008)


@register
class ColorBlockSorting(Task):
    name = "color_block_sorting"
    title = "Color Block Sorting"
    category = "semantic"
    description = "Place RGB blocks onto matching color patches"
    steps = (
        RubricStep("place_red", 3.0, "red block on the red patch"),
        RubricStep("place_green", 3.0, "green block on the green patch"),
        RubricStep("place_blue", 3.0, "blue block on the blue patch"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 750

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        far, near = ws.x[1] - 0.04, ws.x[0] + 0.03
        # Patches in a row across the far side (colours shuffled); blocks scattered on the near side.
        slots = np.array([[far, -0.14], [far, 0.0], [far, 0.14]])
        slots = slots + rng.uniform(-0.015, 0.015, size=slots.shape)
        order = rng.permutation(len(COLORS))
        # A free mid-table spot both arms reach, for blocks that must cross from one arm's side to the other's.
        relay = np.array([rng.uniform(near + 0.02, far - 0.12), 0.0])
        blocks = scatter(rng, len(COLORS), [near, -0.18], [far - 0.12, 0.18], min_dist=0.08, avoid=[relay])
        return Layout(
            seed,
            {
                "patches": {c: slots[order[i]].round(4).tolist() for i, c in enumerate(COLORS)},
                "blocks": {c: blocks[i].round(4).tolist() for i, c in enumerate(COLORS)},
                "block_yaw": {c: round(float(rng.uniform(-np.pi / 4, np.pi / 4)), 4) for c in COLORS},
                "relay": relay.round(4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        for c in COLORS:
            px, py = layout.params["patches"][c]
            objects.add_patch(spec.worldbody, f"patch_{c}", [px, py, z], [PATCH_HALF, PATCH_HALF], c)
            bx, by = layout.params["blocks"][c]
            objects.add_box(
                spec.worldbody,
                f"block_{c}",
                [bx, by, z + BLOCK_HALF],
                [BLOCK_HALF] * 3,
                c,
                yaw=layout.params["block_yaw"][c],
                mass=0.03,
            )

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction(
            goal="Put each colored block on the patch of the same color.",
            steps=(*(f"Place the {c} block on the {c} patch." for c in COLORS), "Return both arms to their rest pose."),
            paraphrases=(
                "Sort the red, green and blue blocks onto their matching colored squares.",
                "Move every block onto the patch that has its color.",
                "Match the blocks to the patches by color.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        targets = {f"place_{c}": (f"block_{c}", layout.params["patches"][c]) for c in COLORS}
        return placed_on_patches(view, targets, PATCH_HALF, 2 * BLOCK_HALF, scored)

    def expert(self, layout: Layout) -> PlannedExpert:
        moves = [(f"block_{c}", layout.params["patches"][c], np.pi / 2) for c in COLORS]
        return patch_sort_expert(moves, layout.params["relay"], BLOCK_HALF, GRASP)
