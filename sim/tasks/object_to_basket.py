"""Object-to-Basket: pick up four everyday objects scattered around a basket and put each into it.

Rubric (report appendix): per object pick up (1) + place (1.25); 4 objects, retract (1). "Pick up" is
the object held and lifted off the table, "place" it lying released inside the basket's walls. The
basket stands mid-table, where both arms reach it; each object is taken by the arm on its side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import baskets, objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.primitives import PickPlaceParams, PlannedExpert

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView


@dataclass(frozen=True)
class Item:
    """An object kind: a box (``size`` = half extents) or an upright cylinder (``size`` = radius, half height)."""

    geom: str
    size: tuple[float, ...]
    colors: tuple[str, ...]
    mass: float
    symmetry: float  # yaw symmetry of its grasp: 0 any side (round), pi across body x only, pi/2 either face pair

    @property
    def half_height(self) -> float:
        return float(self.size[-1])


ITEMS: dict[str, Item] = {
    "can": Item("cylinder", (0.022, 0.04), ("red", "blue", "green"), 0.06, 0.0),
    "bottle": Item("cylinder", (0.018, 0.05), ("white", "blue", "green"), 0.05, 0.0),
    # Narrow along body x: the fingers close across it.
    "sponge": Item("box", (0.022, 0.035, 0.018), ("yellow", "green", "orange"), 0.03, np.pi),
    "block": Item("box", (0.02, 0.02, 0.02), ("red", "blue", "purple"), 0.04, np.pi / 2),
    "box": Item("box", (0.024, 0.03, 0.03), ("white", "orange", "brown"), 0.05, np.pi),
}
N_OBJECTS = 4
BASKET = baskets.BasketShape()
LIFT = 0.03
GRASP = PickPlaceParams(grasp_dz=0.005, hover=0.1)


def object_names(layout: Layout) -> list[str]:
    return [f"obj_{i}" for i in range(len(layout.params["kinds"]))]


def add_item(parent, name: str, kind: str, rgba: str, xy, yaw: float) -> None:
    item = ITEMS[kind]
    z = scene.TABLE_HEIGHT + item.half_height
    if item.geom == "box":
        objects.add_box(parent, name, [xy[0], xy[1], z], item.size, rgba, yaw=yaw, mass=item.mass)
    else:
        objects.add_cylinder(parent, name, [xy[0], xy[1], z], item.size[0], item.size[1], rgba, yaw=yaw, mass=item.mass)


@register
class ObjectToBasket(Task):
    name = "object_to_basket"
    title = "Obj.-to-Basket"
    category = "semantic"
    description = "Pick up 4 objects and place into basket"
    robots = ("aloha", "mobile_aloha")
    steps = tuple(
        step
        for i in range(1, N_OBJECTS + 1)
        for step in (
            RubricStep(f"pick_{i}", 1.0, f"object {i}: pick up"),
            RubricStep(f"place_{i}", 1.25, f"object {i}: place"),
        )
    ) + (RubricStep("retract", 1.0, "retract"),)
    max_steps = 1000

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        kinds = [str(k) for k in rng.choice(list(ITEMS), size=N_OBJECTS, replace=False)]
        params = baskets.layout_around(rng, N_OBJECTS, BASKET)
        params["objects"] = params.pop("props")
        params["kinds"] = kinds
        params["colors"] = [str(rng.choice(ITEMS[k].colors)) for k in kinds]
        params["yaws"] = rng.uniform(-np.pi / 4, np.pi / 4, size=N_OBJECTS).round(4).tolist()
        return Layout(seed, params)

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        p = layout.params
        bx, by = p["basket"]
        baskets.add_basket(spec.worldbody, "basket", [bx, by, scene.TABLE_HEIGHT], BASKET, yaw=p["basket_yaw"])
        for name, kind, rgba, xy, yaw in zip(object_names(layout), p["kinds"], p["colors"], p["objects"], p["yaws"]):
            add_item(spec.worldbody, name, kind, rgba, xy, yaw)

    def instruction(self, layout: Layout) -> Instruction:
        labels = [f"{c} {k}" for k, c in zip(layout.params["kinds"], layout.params["colors"])]
        steps = []
        for label in labels:
            steps += [f"Pick up the {label}.", f"Put the {label} into the basket."]
        listed = ", ".join(labels[:-1]) + f" and the {labels[-1]}"
        return Instruction(
            goal="Put all four objects into the basket.",
            steps=(*steps, "Return both arms to their rest pose."),
            paraphrases=(
                f"Pick up the {listed} and place them in the basket.",
                "Clear the table by putting every object into the basket.",
                "Place each of the four objects inside the basket.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        names = object_names(layout)
        done = set()
        for i, (name, kind) in enumerate(zip(names, layout.params["kinds"]), start=1):
            if predicates.lifted(view, name, z + ITEMS[kind].half_height, LIFT):
                done.add(f"pick_{i}")
            if baskets.in_basket(view, name, "basket", BASKET):
                done.add(f"place_{i}")
        others = {s.key for s in self.steps} - {"retract"}
        if others <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), names):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        kinds = layout.params["kinds"]

        def plan(view: "SimView"):
            return baskets.drop_plan(
                view,
                object_names(layout),
                [ITEMS[k].half_height for k in kinds],
                [ITEMS[k].symmetry for k in kinds],
                BASKET,
                GRASP,
            )

        return PlannedExpert(plan)
