"""Object Matching: find the identical twin of each of two displayed objects and place it beside its twin.

Rubric (report appendix): per pair grasp (2) + place (2.5); 2 pairs, retract (1).

Two "model" objects stand on grey display patches across the far side of the table, each with an
empty white patch beside it. The near side holds the models' twins (same shape, same colour) and
two distractors that share only the shape or only the colour of a model, so matching needs both.
"Grasp" is a twin held and lifted; "place" the twin released on the empty patch beside its model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim import scene
from sim.tasks import objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, SimError, Task, register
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


@dataclass(frozen=True)
class Shape:
    """A graspable prop shape: a box (``half``) or an upright cylinder (``radius``, ``half[2]``)."""

    half: tuple[float, float, float]
    radius: float = 0.0  # > 0: a cylinder
    symmetry: float = np.pi / 2  # yaw symmetry the fingers may use (0: any yaw)
    grasp_dz: float = 0.006

    def add(self, parent: "mujoco.MjsBody", name: str, pos, rgba: str, yaw: float) -> "mujoco.MjsBody":
        if self.radius > 0:
            return objects.add_cylinder(parent, name, pos, self.radius, self.half[2], rgba, yaw=yaw, mass=0.04)
        return objects.add_box(parent, name, pos, self.half, rgba, yaw=yaw, mass=0.04)


SHAPES: dict[str, Shape] = {
    "cube": Shape((0.018, 0.018, 0.018)),
    "cylinder": Shape((0.019, 0.019, 0.022), radius=0.019, symmetry=0.0),
    # Long along body y: the fingers close across its narrow x.
    "bar": Shape((0.014, 0.035, 0.016), symmetry=np.pi),
    "puck": Shape((0.026, 0.026, 0.013), radius=0.026, symmetry=0.0, grasp_dz=0.003),
}
COLORS = ("red", "green", "blue", "yellow", "purple", "orange")
N_PAIRS = 2
PATCH_HALF = 0.045
STATION_GAP = 0.095  # model patch centre to target patch centre (along y)
LIFT = 0.03


def describe(kind: dict) -> str:
    return f"{kind['color']} {kind['shape']}"


@register
class ObjectMatching(Task):
    name = "object_matching"
    title = "Object Matching"
    category = "semantic"
    description = "Match object pairs, place at positions"
    steps = (
        *(
            s
            for k in range(N_PAIRS)
            for s in (
                RubricStep(f"grasp_{k + 1}", 2.0, f"grasp (pair {k + 1})"),
                RubricStep(f"place_{k + 1}", 2.5, f"place (pair {k + 1})"),
            )
        ),
        RubricStep("retract", 1.0, "retract"),
    )
    max_steps = 900

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        models = _sample_models(rng)
        distractors = [_distractor(rng, m, models) for m in models]
        far, near = ws.x[1] - 0.04, ws.x[0] + 0.02
        # One station per side of the table; which patch of a station holds the model is random.
        stations = []
        for k, side in enumerate(rng.permutation([-1.0, 1.0])):
            centre = np.array([far + rng.uniform(-0.01, 0.01), side * rng.uniform(0.12, 0.15)])
            flip = float(rng.choice([-1.0, 1.0])) * STATION_GAP / 2
            stations.append(
                {"model": (centre + [0.0, flip]).round(4).tolist(), "target": (centre - [0.0, flip]).round(4).tolist()}
            )
        relay = np.array([near + rng.uniform(0.02, 0.06), 0.0])
        spots = scatter(rng, 2 * N_PAIRS, [near, -0.22], [far - 0.13, 0.22], min_dist=0.1, avoid=[relay])
        order = rng.permutation(2 * N_PAIRS)  # which spot holds which loose object
        loose = [*models, *distractors]
        return Layout(
            seed,
            {
                "models": models,
                "stations": stations,
                "loose": [loose[i] for i in order],
                "loose_pos": spots.round(4).tolist(),
                "twins": [int(np.flatnonzero(order == k)[0]) for k in range(N_PAIRS)],
                "loose_yaw": rng.uniform(-np.pi / 4, np.pi / 4, size=2 * N_PAIRS).round(4).tolist(),
                "model_yaw": rng.uniform(-np.pi / 4, np.pi / 4, size=N_PAIRS).round(4).tolist(),
                "relay": relay.round(4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        p = layout.params
        for k, (kind, st) in enumerate(zip(p["models"], p["stations"])):
            objects.add_patch(spec.worldbody, f"display_{k + 1}", [*st["model"], z], [PATCH_HALF] * 2, "grey")
            objects.add_patch(spec.worldbody, f"target_{k + 1}", [*st["target"], z], [PATCH_HALF] * 2, "white")
            shape = SHAPES[kind["shape"]]
            shape.add(
                spec.worldbody, f"model_{k + 1}", [*st["model"], z + shape.half[2]], kind["color"], p["model_yaw"][k]
            )
        for i, (kind, (x, y), yaw) in enumerate(zip(p["loose"], p["loose_pos"], p["loose_yaw"])):
            shape = SHAPES[kind["shape"]]
            shape.add(spec.worldbody, f"object_{i}", [x, y, z + shape.half[2]], kind["color"], yaw)

    def instruction(self, layout: Layout) -> Instruction:
        steps = []
        for kind in layout.params["models"]:
            steps += [
                f"Pick up the loose {describe(kind)}.",
                f"Place it on the empty patch beside the other {describe(kind)}.",
            ]
        return Instruction(
            goal="Place each displayed object's identical twin on the empty patch beside it.",
            steps=(*steps, "Return both arms to their rest pose."),
            paraphrases=(
                "Match the objects: put each object's twin next to it.",
                "Find the identical copies of the two displayed objects and set each beside its match.",
                "Pair up the identical objects by placing each twin on the free spot next to its partner.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        p = layout.params
        done = set()
        for k, i in enumerate(p["twins"]):
            twin, shape = f"object_{i}", SHAPES[p["loose"][i]["shape"]]
            if predicates.lifted(view, twin, z + shape.half[2], LIFT):
                done.add(f"grasp_{k + 1}")
            target = [*p["stations"][k]["target"], z]
            if predicates.placed_in(view, twin, target, [PATCH_HALF + 0.005] * 2, max_height=2 * shape.half[2] + 0.01):
                done.add(f"place_{k + 1}")
        if {f"place_{k + 1}" for k in range(N_PAIRS)} <= (scored | done) and predicates.retracted(
            view, predicates.home_ee_base(view), [f"object_{i}" for i in range(2 * N_PAIRS)]
        ):
            done.add("retract")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT
        p = layout.params

        def plan(view: "SimView"):
            frames = arm_frames(view)
            steps = []
            for k, i in enumerate(p["twins"]):
                twin, shape = f"object_{i}", SHAPES[p["loose"][i]["shape"]]
                grasp = PickPlaceParams(grasp_dz=shape.grasp_dz)
                target = base_point(view, [*p["stations"][k]["target"], z + shape.half[2]])
                relay = base_point(view, [*p["relay"], z + shape.half[2]])
                here = base_point(view, view.body_pos(twin))
                steps += transfer_plan(frames, twin, here, target, relay, grasp, shape.symmetry)
            return with_retreats([ready_both(), *steps, home_both()])

        return PlannedExpert(plan)


def _sample_models(rng: np.random.Generator) -> list[dict]:
    """Two model objects differing in both shape and colour."""
    shapes = rng.choice(list(SHAPES), size=N_PAIRS, replace=False)
    colors = rng.choice(COLORS, size=N_PAIRS, replace=False)
    return [{"shape": str(s), "color": str(c)} for s, c in zip(shapes, colors)]


def _distractor(rng: np.random.Generator, model: dict, models: list[dict]) -> dict:
    """An object sharing exactly one of ``model``'s shape and colour, and identical to no model."""
    for _ in range(50):
        if rng.random() < 0.5:
            kind = {"shape": model["shape"], "color": str(rng.choice([c for c in COLORS if c != model["color"]]))}
        else:
            kind = {"shape": str(rng.choice([s for s in SHAPES if s != model["shape"]])), "color": model["color"]}
        if kind not in models:
            return kind
    raise SimError(f"no distractor for {describe(model)}")  # pragma: no cover
