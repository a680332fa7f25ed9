"""Toy Basket Placement: pick up four toys and drop them into a loose basket without tipping it over.

Rubric (report appendix): 2 pts per toy (4 toys), basket stable (1), retract (1).

The basket is a free body standing on the table: an arm that bumps it shoves or tips it, and a toy
dropped on its rim can knock it over. A toy scores once it lies released inside the basket's walls
(checked in the basket's own frame) while the basket is upright; "basket stable" is judged once all
four toys are in: the basket still upright (tilt below ``STABLE_TILT``) and not displaced more than
``STABLE_SHIFT`` from where it stood.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim import scene
from sim.tasks import baskets, objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, Task, register
from sim.tasks.primitives import PickPlaceParams, PlannedExpert

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

N_TOYS = 4
BASKET = baskets.BasketShape(inner_half=(0.09, 0.09), wall_height=0.06)
BASKET_MASS = 0.4
STABLE_TILT = np.deg2rad(8.0)
STABLE_SHIFT = 0.03  # [m] the basket's centre from where it stood
GRASP = PickPlaceParams(grasp_dz=0.005, hover=0.1)


@dataclass(frozen=True)
class Toy:
    """A toy's grasp geometry: its origin's height above the table and the yaw symmetry of its grasp."""

    half_height: float
    symmetry: float  # 0: round, any side; pi: across body x only; pi/2: either face pair
    mass: float
    colors: tuple[str, ...]


TOYS: dict[str, Toy] = {
    "duck": Toy(0.022, 0.0, 0.04, ("yellow",)),
    "teddy": Toy(0.022, 0.0, 0.05, ("brown", "orange")),
    "car": Toy(0.014, np.pi, 0.05, ("red", "blue", "green")),
    "block": Toy(0.02, np.pi / 2, 0.04, ("red", "blue", "purple", "green")),
    "ball": Toy(0.024, 0.0, 0.04, ("red", "blue", "purple")),
}


def toy_names(layout: Layout) -> list[str]:
    return [f"toy_{i}" for i in range(len(layout.params["kinds"]))]


def _visual(body: mujoco.MjsBody, name: str, gtype: mujoco.mjtGeom, size, rgba, pos) -> None:
    objects._geom(body, name, gtype, size, objects.color(rgba), None, pos=pos)


def _round_body(parent, name: str, xy, radius: float, rgba: str, mass: float, yaw: float) -> mujoco.MjsBody:
    """A sphere on a hidden flat foot (so it does not roll away), origin at the sphere's centre."""
    body = parent.add_body(name=name, pos=[xy[0], xy[1], scene.TABLE_HEIGHT + radius], quat=objects.yaw_quat(yaw))
    body.add_freejoint(name=f"{name}/free")
    c = objects.color(rgba)
    objects._geom(body, f"{name}/body", mujoco.mjtGeom.mjGEOM_SPHERE, [radius], c, objects.GRIPPABLE, mass=0.9 * mass)
    objects._geom(
        body,
        f"{name}/foot",
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        [0.55 * radius, 0.002],
        c,
        objects.GRIPPABLE,
        pos=[0, 0, -radius + 0.002],
        mass=0.1 * mass,
    )
    objects._inertial(body, mass, [0.8 * radius] * 3)
    return body


def add_toy(parent: mujoco.MjsBody, name: str, kind: str, rgba: str, xy, yaw: float) -> None:
    toy = TOYS[kind]
    sphere = mujoco.mjtGeom.mjGEOM_SPHERE
    if kind == "duck":
        body = _round_body(parent, name, xy, toy.half_height, rgba, toy.mass, yaw)
        # The head sits above and ahead of the body, narrower than it: clear of the closing fingers.
        _visual(body, f"{name}/head", sphere, [0.013], rgba, [0.012, 0, 0.024])
        _visual(
            body, f"{name}/beak", mujoco.mjtGeom.mjGEOM_ELLIPSOID, [0.008, 0.005, 0.003], "orange", [0.026, 0, 0.022]
        )
    elif kind == "teddy":
        body = _round_body(parent, name, xy, toy.half_height, rgba, toy.mass, yaw)
        _visual(body, f"{name}/head", sphere, [0.015], rgba, [0, 0, 0.034])
        for side in (-1, 1):
            _visual(body, f"{name}/ear{side}", sphere, [0.006], rgba, [0, side * 0.011, 0.047])
    elif kind == "ball":
        body = _round_body(parent, name, xy, toy.half_height, rgba, toy.mass, yaw)
        _visual(
            body,
            f"{name}/stripe",
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [toy.half_height + 0.0005, 0.003],
            "white",
            [0, 0, 0],
        )
    elif kind == "car":
        # Narrow along body x (the fingers close across it), long along y; wheels are decoration.
        body = objects.add_box(
            parent,
            name,
            [xy[0], xy[1], scene.TABLE_HEIGHT + toy.half_height],
            [0.019, 0.038, toy.half_height],
            rgba,
            yaw=yaw,
            mass=toy.mass,
        )
        _visual(
            body,
            f"{name}/cabin",
            mujoco.mjtGeom.mjGEOM_BOX,
            [0.016, 0.018, 0.008],
            "white",
            [0, -0.005, toy.half_height + 0.008],
        )
        wheel = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]  # cylinder axis along body x
        for k, (wx, wy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
            objects._geom(
                body,
                f"{name}/wheel{k}",
                mujoco.mjtGeom.mjGEOM_CYLINDER,
                [0.009, 0.002],
                objects.color("black"),
                None,
                pos=[wx * 0.0195, wy * 0.024, -0.004],
                quat=wheel,
            )
    else:
        body = objects.add_box(
            parent,
            name,
            [xy[0], xy[1], scene.TABLE_HEIGHT + toy.half_height],
            [toy.half_height] * 3,
            rgba,
            yaw=yaw,
            mass=toy.mass,
        )
        _visual(
            body,
            f"{name}/letter",
            mujoco.mjtGeom.mjGEOM_BOX,
            [0.009, 0.009, 0.0005],
            "white",
            [0, 0, toy.half_height + 0.0005],
        )


def basket_stable(view: "SimView", layout: Layout) -> bool:
    """The basket upright and where it stood (its floor's centre, in world xy)."""
    shift = np.linalg.norm(view.body_pos("basket")[:2] - np.asarray(layout.params["basket"]))
    return baskets.tilt(view, "basket") < STABLE_TILT and float(shift) < STABLE_SHIFT


@register
class ToyBasketPlacement(Task):
    name = "toy_basket_placement"
    title = "Toy Basket Placement"
    category = "semantic"
    description = "Pick up 4 toys and place into basket without tipping"
    robots = ("aloha", "mobile_aloha")
    steps = (
        *(RubricStep(f"toy_{i}", 2.0, f"toy {i} in the basket") for i in range(1, N_TOYS + 1)),
        RubricStep("basket_stable", 1.0, "basket stable"),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 1000

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        kinds = [str(k) for k in rng.choice(list(TOYS), size=N_TOYS, replace=False)]
        params = baskets.layout_around(rng, N_TOYS, BASKET)
        params["toys"] = params.pop("props")
        params["kinds"] = kinds
        params["colors"] = [str(rng.choice(TOYS[k].colors)) for k in kinds]
        params["yaws"] = rng.uniform(-np.pi / 4, np.pi / 4, size=N_TOYS).round(4).tolist()
        return Layout(seed, params)

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        p = layout.params
        bx, by = p["basket"]
        baskets.add_basket(
            spec.worldbody,
            "basket",
            [bx, by, scene.TABLE_HEIGHT],
            BASKET,
            "wood",
            yaw=p["basket_yaw"],
            free=True,
            mass=BASKET_MASS,
        )
        for name, kind, rgba, xy, yaw in zip(toy_names(layout), p["kinds"], p["colors"], p["toys"], p["yaws"]):
            add_toy(spec.worldbody, name, kind, rgba, xy, yaw)

    def instruction(self, layout: Layout) -> Instruction:
        labels = [
            f"{c} {k}" if len(TOYS[k].colors) > 1 else k
            for k, c in zip(layout.params["kinds"], layout.params["colors"])
        ]
        return Instruction(
            goal="Put the four toys into the basket without tipping it over.",
            steps=(
                *(f"Pick up the {label} and drop it into the basket." for label in labels),
                "Keep the basket standing upright where it is.",
                "Return both arms to their rest pose.",
            ),
            paraphrases=(
                "Tidy the toys away into the basket, careful not to knock the basket over.",
                "Place each toy in the basket and leave the basket standing.",
                "Drop all four toys into the basket without upsetting it.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        names = toy_names(layout)
        done = {f"toy_{i}" for i, n in enumerate(names, start=1) if baskets.in_basket(view, n, "basket", BASKET)}
        toys = {f"toy_{i}" for i in range(1, len(names) + 1)}
        # Judged with all four toys in it now: a basket that tipped and spilled them cannot score.
        if toys <= done and basket_stable(view, layout):
            done.add("basket_stable")
        if (toys | {"basket_stable"}) <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), names
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        kinds = layout.params["kinds"]

        def plan(view: "SimView"):
            return baskets.drop_plan(
                view,
                toy_names(layout),
                [TOYS[k].half_height for k in kinds],
                [TOYS[k].symmetry for k in kinds],
                BASKET,
                GRASP,
            )

        return PlannedExpert(plan)
