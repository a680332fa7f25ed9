"""Fruit Sorting: pick the fruit the instruction names and put it into the tray the instruction names.

Rubric (report appendix): Grasp (4), correct tray (5), retract (1). Two other fruits lie on the
table as distractors and a second tray stands beside the designated one.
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

FRUIT_KINDS = tuple(objects.FRUITS)
TRAY_COLORS = ("blue", "white", "purple")
N_FRUITS = 3
TRAY_INNER = (0.065, 0.065)
TRAY_FLOOR = 0.004
TRAY_WALL_HEIGHT = 0.02
LIFT = 0.03  # how high the named fruit must rise off the table to count as grasped
GRASP = PickPlaceParams(grasp_dz=0.01)


@register
class FruitSorting(Task):
    name = "fruit_sorting"
    title = "Fruit Sorting"
    category = "semantic"
    description = "Grasp specified fruit per instruction and place into designated tray"
    steps = (
        RubricStep("grasp", 4.0, "grasp the named fruit"),
        RubricStep("tray", 5.0, "correct tray"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 600

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        far, near = ws.x[1] - 0.05, ws.x[0] + 0.02
        kinds = [str(k) for k in rng.choice(FRUIT_KINDS, size=N_FRUITS, replace=False)]
        tray_colors = [str(c) for c in rng.choice(TRAY_COLORS, size=2, replace=False)]
        trays = np.array([[far, -0.12], [far, 0.12]]) + rng.uniform(-0.01, 0.01, size=(2, 2))
        relay = np.array([rng.uniform(near + 0.02, near + 0.08), 0.0])
        fruits = scatter(rng, N_FRUITS, [near, -0.2], [far - 0.12, 0.2], min_dist=0.09, avoid=[relay])
        return Layout(
            seed,
            {
                "fruits": {k: fruits[i].round(4).tolist() for i, k in enumerate(kinds)},
                "fruit_yaw": {k: round(float(rng.uniform(-np.pi, np.pi)), 4) for k in kinds},
                "target": kinds[int(rng.integers(N_FRUITS))],
                "trays": {c: trays[i].round(4).tolist() for i, c in enumerate(tray_colors)},
                "target_tray": tray_colors[int(rng.integers(2))],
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
        for kind, (x, y) in layout.params["fruits"].items():
            rest = objects.FRUITS[kind].rest_height
            objects.add_fruit(spec.worldbody, kind, kind, [x, y, z + rest], yaw=layout.params["fruit_yaw"][kind])

    def instruction(self, layout: Layout) -> Instruction:
        fruit, tray = layout.params["target"], layout.params["target_tray"]
        return Instruction(
            goal=f"Put the {fruit} into the {tray} tray.",
            steps=(
                f"Pick up the {fruit}.",
                f"Place the {fruit} in the {tray} tray.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Pick up the {fruit} and drop it in the {tray} tray.",
                f"Move the {fruit} into the {tray} tray.",
                f"Grab the {fruit} and sort it into the {tray} tray.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        fruit = layout.params["target"]
        z = scene.TABLE_HEIGHT
        done = set()
        if predicates.lifted(view, fruit, z + objects.FRUITS[fruit].rest_height, LIFT):
            done.add("grasp")
        tray = [*layout.params["trays"][layout.params["target_tray"]], z + TRAY_FLOOR]
        if predicates.placed_in(view, fruit, tray, TRAY_INNER, max_height=0.06):
            done.add("tray")
        if {"grasp", "tray"} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), list(layout.params["fruits"])
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT
        fruit = layout.params["target"]
        shape = objects.FRUITS[fruit]
        # Round fruit can be taken from any side; an elongated one across its long (body y) axis.
        symmetry = np.pi if shape.segments else 0.0

        def plan(view: "SimView"):
            frames = arm_frames(view)
            tx, ty = layout.params["trays"][layout.params["target_tray"]]
            target = base_point(view, [tx, ty, z + TRAY_FLOOR + shape.rest_height])
            relay = base_point(view, [*layout.params["relay"], z + shape.rest_height])
            steps = transfer_plan(frames, fruit, base_point(view, view.body_pos(fruit)), target, relay, GRASP, symmetry)
            return with_retreats([ready_both(), *steps, home_both()])

        return PlannedExpert(plan)
