"""Block Sorting: sort five coloured blocks by colour into the trays of matching colour.

Rubric (report appendix): 2 pts per correct placement, 5 blocks total.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.placement import scatter
from sim.tasks.primitives import (
    PickPlaceParams,
    PlannedExpert,
    arm_frames,
    base_point,
    home_both,
    ready_both,
    transfer_plan,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

COLORS = ("red", "green", "blue")
N_BLOCKS = 5
BLOCK_HALF = 0.018
TRAY_INNER = (0.06, 0.06)  # half extents of a tray's floor
TRAY_FLOOR = 0.004
TRAY_WALL_HEIGHT = 0.015
# Where the k-th block of a colour goes inside its tray (tray frame); diagonal, so fingers clear neighbours.
SLOTS = ((-0.028, -0.028), (0.028, 0.028), (-0.028, 0.028), (0.028, -0.028), (0.0, 0.0))
GRASP = PickPlaceParams(grasp_dz=0.008, release_width=0.75)


@register
class BlockSorting(Task):
    name = "block_sorting"
    title = "Block Sorting"
    category = "semantic"
    description = "Sort 5 colored blocks by color into matching trays"
    steps = tuple(RubricStep(f"place_{i}", 2.0, f"block {i + 1} in the tray of its colour") for i in range(N_BLOCKS))
    max_steps = 1200

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        far, near = ws.x[1] - 0.05, ws.x[0] + 0.02
        trays = np.array([[far, -0.15], [far, 0.0], [far, 0.15]]) + rng.uniform(-0.01, 0.01, size=(3, 2))
        order = rng.permutation(len(COLORS))
        # Every colour at least once, the rest drawn at random, then shuffled over the blocks.
        block_colors = list(COLORS) + list(rng.choice(COLORS, size=N_BLOCKS - len(COLORS)))
        rng.shuffle(block_colors)
        relay = np.array([rng.uniform(near + 0.02, near + 0.08), 0.0])
        blocks = scatter(rng, N_BLOCKS, [near, -0.22], [far - 0.11, 0.22], min_dist=0.075, avoid=[relay])
        return Layout(
            seed,
            {
                "trays": {c: trays[order[i]].round(4).tolist() for i, c in enumerate(COLORS)},
                "block_colors": [str(c) for c in block_colors],
                "blocks": blocks.round(4).tolist(),
                "block_yaw": rng.uniform(-np.pi / 4, np.pi / 4, size=N_BLOCKS).round(4).tolist(),
                "relay": relay.round(4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        for c, (x, y) in layout.params["trays"].items():
            objects.add_tray(
                spec.worldbody, f"tray_{c}", [x, y, z], TRAY_INNER, c, wall_height=TRAY_WALL_HEIGHT, floor=TRAY_FLOOR
            )
        for i, (c, (x, y), yaw) in enumerate(
            zip(layout.params["block_colors"], layout.params["blocks"], layout.params["block_yaw"])
        ):
            objects.add_box(
                spec.worldbody, f"block_{i}", [x, y, z + BLOCK_HALF], [BLOCK_HALF] * 3, c, yaw=yaw, mass=0.03
            )

    def instruction(self, layout: Layout) -> Instruction:
        colors = layout.params["block_colors"]
        steps = []
        for i, c in enumerate(colors):
            nth = sum(1 for k in range(i) if colors[k] == c)
            which = "a" if colors.count(c) == 1 or nth == 0 else "another"
            steps.append(f"Pick up {which} {c} block and put it in the {c} tray.")
        return Instruction(
            goal="Sort the blocks by color into the matching trays.",
            steps=tuple(steps),
            paraphrases=(
                "Put every block into the tray of the same color.",
                "Place each colored block in its matching tray.",
                "Sort all five blocks into the red, green and blue trays by color.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        floor = scene.TABLE_HEIGHT + TRAY_FLOOR
        done = set()
        for i, c in enumerate(layout.params["block_colors"]):
            tray = [*layout.params["trays"][c], floor]
            if predicates.placed_in(view, f"block_{i}", tray, TRAY_INNER, max_height=2 * BLOCK_HALF + 0.01):
                done.add(f"place_{i}")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT

        def plan(view: "SimView"):
            frames = arm_frames(view)
            relay = base_point(view, [*layout.params["relay"], z + BLOCK_HALF])
            used = {c: 0 for c in COLORS}
            steps = []
            for i, c in enumerate(layout.params["block_colors"]):
                sx, sy = SLOTS[used[c]]
                used[c] += 1
                tx, ty = layout.params["trays"][c]
                target = base_point(view, [tx + sx, ty + sy, z + TRAY_FLOOR + BLOCK_HALF])
                block = f"block_{i}"
                steps += transfer_plan(frames, block, base_point(view, view.body_pos(block)), target, relay, GRASP)
            return with_retreats([ready_both(), *steps, home_both()])

        return PlannedExpert(plan)
