"""Fruit Basket Placement: put the three fruits the instruction names into a basket, leaving the others out.

Rubric (report appendix): 3 pts per correct fruit, 3 fruits, retract (1). Five fruits lie around the
basket; the instruction names three of them. A named fruit scores once it lies released in the
basket; a distractor in the basket scores nothing, and "retract" needs the basket free of them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import baskets, objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.primitives import PickPlaceParams, PlannedExpert

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

FRUIT_KINDS = tuple(objects.FRUITS)
N_TARGETS = 3
BASKET = baskets.BasketShape(inner_half=(0.1, 0.1), wall_height=0.05)
GRASP = PickPlaceParams(grasp_dz=0.01, hover=0.1)


def symmetry(kind: str) -> float:
    """Round fruit can be taken from any side; an elongated one across its long (body y) axis."""
    return np.pi if objects.FRUITS[kind].segments else 0.0


def in_basket(view: "SimView", kind: str) -> bool:
    return baskets.in_basket(view, kind, "basket", BASKET)


@register
class FruitBasketPlacement(Task):
    name = "fruit_basket_placement"
    title = "Fruit Basket Placement"
    category = "semantic"
    description = "Place specified fruits into basket"
    robots = ("aloha", "mobile_aloha")
    steps = (
        *(RubricStep(f"fruit_{i}", 3.0, f"correct fruit {i} in the basket") for i in range(1, N_TARGETS + 1)),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 900

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        kinds = [str(k) for k in rng.permutation(FRUIT_KINDS)]
        params = baskets.layout_around(rng, len(kinds), BASKET, min_dist=0.08)
        params["fruits"] = {k: xy for k, xy in zip(kinds, params.pop("props"))}
        params["fruit_yaw"] = {k: round(float(rng.uniform(-np.pi, np.pi)), 4) for k in kinds}
        params["targets"] = [str(k) for k in rng.choice(kinds, size=N_TARGETS, replace=False)]
        return Layout(seed, params)

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        p = layout.params
        bx, by = p["basket"]
        baskets.add_basket(spec.worldbody, "basket", [bx, by, scene.TABLE_HEIGHT], BASKET, yaw=p["basket_yaw"])
        for kind, (x, y) in p["fruits"].items():
            rest = objects.FRUITS[kind].rest_height
            objects.add_fruit(spec.worldbody, kind, kind, [x, y, scene.TABLE_HEIGHT + rest], yaw=p["fruit_yaw"][kind])

    def instruction(self, layout: Layout) -> Instruction:
        a, b, c = layout.params["targets"]
        return Instruction(
            goal=f"Put the {a}, the {b} and the {c} into the basket.",
            steps=(
                *(f"Pick up the {k} and put it in the basket." for k in (a, b, c)),
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                f"Place the {a}, {b} and {c} in the basket and leave the other fruit on the table.",
                f"Only the {a}, the {b} and the {c} go into the basket.",
                f"Fill the basket with the {a}, the {b} and the {c}.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        targets = layout.params["targets"]
        done = {f"fruit_{i}" for i, k in enumerate(targets, start=1) if in_basket(view, k)}
        wrong = [k for k in layout.params["fruits"] if k not in targets and in_basket(view, k)]
        fruits = {f"fruit_{i}" for i in range(1, len(targets) + 1)}
        if (
            fruits <= (scored | done)
            and not wrong
            and predicates.retracted(view, predicates.home_ee_base(view), list(layout.params["fruits"]))
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        targets = layout.params["targets"]

        def plan(view: "SimView"):
            return baskets.drop_plan(
                view,
                targets,
                [objects.FRUITS[k].rest_height for k in targets],
                [symmetry(k) for k in targets],
                BASKET,
                GRASP,
            )

        return PlannedExpert(plan)
