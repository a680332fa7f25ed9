"""Number Ordering: put seven number cards into a row of seven slots, in the order a stated pattern gives.

Rubric (report appendix): 1 pt per correct card (7 total), 3 bonus for all correct.

Cards are flat tiles whose numbers are textures drawn at build time (:mod:`sim.tasks.labels`). The
pattern is sampled per layout (ascending, descending, odd numbers first, even numbers first) and
stated in the instruction; slots are counted from the robot's left (+y), which is also the left of
the head camera's image. A slot scores while the right card lies in it, face up and released; the
bonus while all seven do at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from sim import scene
from sim.tasks import labels, objects, predicates
from sim.tasks.base import Instruction, Layout, RubricStep, SimError, Task, register
from sim.tasks.placement import scatter
from sim.tasks.primitives import (
    REACH,
    ArmFrame,
    PickPlaceParams,
    PlannedExpert,
    Ready,
    Segment,
    arm_frames,
    base_point,
    best_arm,
    body_point,
    body_yaw_base,
    grasp_yaw,
    home_both,
    pick,
    pick_place_body,
    place,
    ready_both,
    top_down_rot,
    with_retreats,
)

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.tasks.primitives import Plan
    from sim.view import SimView

N_CARDS = 7
# A tile: 5 cm deep (x, the fingers close across it), 4.4 cm wide (y, along the slot row), 1.6 cm thick.
CARD_HALF = (0.025, 0.022, 0.008)
SLOT_PITCH = 0.065  # the fingers (6 cm wide across their closing axis) clear a neighbouring card
SLOT_HALF = (0.034, 0.026)  # a card's centre within this of a slot's counts as in it
FACE_UP = np.cos(np.deg2rad(20.0))
PATTERNS = {
    "ascending": "in ascending order, smallest first",
    "descending": "in descending order, largest first",
    "odd_first": "with the odd numbers first in ascending order, then the even numbers in ascending order",
    "even_first": "with the even numbers first in ascending order, then the odd numbers in ascending order",
}
GRASP = PickPlaceParams(grasp_dz=0.004, release_dz=0.006)


def pattern_order(numbers: Sequence[int], pattern: str) -> list[int]:
    """Indices of ``numbers`` in the order ``pattern`` puts them (slot 1 first)."""
    idx = sorted(range(len(numbers)), key=lambda i: numbers[i])
    if pattern == "ascending":
        return idx
    if pattern == "descending":
        return idx[::-1]
    if pattern in ("odd_first", "even_first"):
        odd = [i for i in idx if numbers[i] % 2]
        even = [i for i in idx if not numbers[i] % 2]
        return odd + even if pattern == "odd_first" else even + odd
    raise SimError(f"unknown number pattern {pattern!r}; valid: {', '.join(PATTERNS)}")


def card_ok(view: "SimView", card: str, slot: Sequence[float]) -> bool:
    """``card`` lies released and face up in the slot centred at world ``slot`` (x, y, surface z)."""
    face_up = float(view.body_rot(card)[2, 2]) > FACE_UP
    return face_up and predicates.placed_in(view, card, slot, SLOT_HALF, max_height=2 * CARD_HALF[2] + 0.01)


@register
class NumberOrdering(Task):
    name = "number_ordering"
    title = "Number Ordering"
    category = "semantic"
    description = "Arrange number cards in correct sequence based on a pattern"
    robots = ("aloha",)
    steps = (
        *(RubricStep(f"card_{k + 1}", 1.0, f"correct card in slot {k + 1}") for k in range(N_CARDS)),
        RubricStep("all_correct", 3.0, "bonus for all correct"),
    )
    max_steps = 1500

    def sample_layout(self, seed: int) -> Layout:
        rng = np.random.default_rng(seed)
        ws = scene.WORKSPACE
        pattern = str(rng.choice(list(PATTERNS)))
        numbers = _sample_numbers(rng, pattern)
        # Slots in a row across the far side, slot 1 on the robot's left (+y).
        row_x = ws.x[1] - 0.04 + rng.uniform(-0.01, 0.01)
        slot_y = (np.arange(N_CARDS)[::-1] - (N_CARDS - 1) / 2) * SLOT_PITCH + rng.uniform(-0.01, 0.01)
        near = ws.x[0] + 0.02
        relay = np.array([near + 0.1, rng.uniform(-0.03, 0.03)])
        cards = scatter(rng, N_CARDS, [near, -0.24], [near + 0.13, 0.24], min_dist=0.09, avoid=[relay])
        return Layout(
            seed,
            {
                "pattern": pattern,
                "numbers": numbers,
                "order": pattern_order(numbers, pattern),
                "slots": [[round(float(row_x), 4), round(float(y), 4)] for y in slot_y],
                "cards": cards.round(4).tolist(),
                "card_yaw": rng.uniform(-0.35, 0.35, size=N_CARDS).round(4).tolist(),
                "relay": relay.round(4).tolist(),
            },
        )

    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        scene.add_table(spec)
        z = scene.TABLE_HEIGHT
        for k, (x, y) in enumerate(layout.params["slots"]):
            objects.add_patch(spec.worldbody, f"slot_{k + 1}", [x, y, z], SLOT_HALF, (0.75, 0.72, 0.62, 1.0))
        hx, hy, hz = CARD_HALF
        for i, (n, (x, y), yaw) in enumerate(
            zip(layout.params["numbers"], layout.params["cards"], layout.params["card_yaw"])
        ):
            body = objects.add_box(spec.worldbody, f"card_{i}", [x, y, z + hz], CARD_HALF, "white", yaw=yaw, mass=0.02)
            mat = labels.add_image_material(spec, f"card_{i}_face", labels.number_image(int(n)))
            # Upright for a reader looking along +x (the head camera; a person at the robot's side).
            labels.add_label(body, f"card_{i}/face", mat, [0.0, 0.0, hz + 0.0005], (hy - 0.002, hx - 0.002))

    def instruction(self, layout: Layout) -> Instruction:
        numbers, order = layout.params["numbers"], layout.params["order"]
        how = PATTERNS[layout.params["pattern"]]
        seq = ", ".join(str(numbers[i]) for i in order)
        return Instruction(
            goal=f"Arrange the number cards in the slots from left to right {how}.",
            steps=tuple(f"Put the card with {numbers[i]} in slot {k + 1} from the left." for k, i in enumerate(order)),
            paraphrases=(
                f"Place the seven number cards into the row of slots, left to right, {how}.",
                f"Order the cards left to right {how}.",
                f"Sort the number cards into the slots so that they read {seq} from left to right.",
            ),
        )

    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        z = scene.TABLE_HEIGHT
        done = {
            f"card_{k + 1}"
            for k, i in enumerate(layout.params["order"])
            if card_ok(view, f"card_{i}", [*layout.params["slots"][k], z])
        }
        if len(done) == N_CARDS:
            done.add("all_correct")
        return done

    def expert(self, layout: Layout) -> PlannedExpert:
        z = scene.TABLE_HEIGHT

        def plan(view: "SimView") -> "Plan":
            frames = arm_frames(view)
            relay = base_point(view, [*layout.params["relay"], z + CARD_HALF[2]])
            steps: list = []
            for k, i in enumerate(layout.params["order"]):
                card = f"card_{i}"
                target = base_point(view, [*layout.params["slots"][k], z + CARD_HALF[2]])
                here = base_point(view, view.body_pos(card))
                steps += squared_transfer(frames, card, here, target, relay, 0.0, GRASP)
            return with_retreats([ready_both(), *steps, home_both()])

        return PlannedExpert(plan)


def _sample_numbers(rng: np.random.Generator, pattern: str) -> list[int]:
    """Seven distinct card numbers; the odd/even patterns get at least two of each parity."""
    for _ in range(100):
        numbers = sorted(int(n) for n in rng.choice(np.arange(1, 21), size=N_CARDS, replace=False))
        odd = sum(n % 2 for n in numbers)
        if pattern not in ("odd_first", "even_first") or 2 <= odd <= N_CARDS - 2:
            return [int(n) for n in rng.permutation(numbers)]
    raise SimError("could not sample card numbers with both parities")  # pragma: no cover


# --- expert pieces -----------------------------------------------------------------------------------


def squared_pick_place(
    frame: ArmFrame,
    body: str,
    place_base: Sequence[float],
    goal_yaw: float,
    p: PickPlaceParams,
) -> list[Segment]:
    """Top-down pick of ``body`` across its x faces, then place it at ``place_base`` turned to ``goal_yaw``.

    Unlike :func:`pick_place_body` (which keeps the heading relative to the arm), the card ends
    square to the slot row and readable: the wrist turns by the body's own yaw error on the way.
    """
    chosen: dict[str, float] = {}

    def grasp_rot(view: "SimView") -> np.ndarray:
        at = base_point(view, view.body_pos(body))
        yaw = body_yaw_base(view, body)
        closing = grasp_yaw(yaw, frame.yaw_at(at), np.pi)  # along body x, whichever finger is nearer
        chosen["offset"] = closing - yaw
        return top_down_rot(closing)

    def place_rot(view: "SimView") -> np.ndarray:
        return top_down_rot(goal_yaw + chosen.get("offset", 0.0))

    return pick(body_point(body), grasp_rot, p) + place(np.asarray(place_base, dtype=float), place_rot, p)


def squared_transfer(
    frames: dict[str, ArmFrame],
    body: str,
    pick_base: Sequence[float],
    place_base: Sequence[float],
    relay_base: Sequence[float],
    goal_yaw: float,
    p: PickPlaceParams,
) -> "Plan":
    """As :func:`sim.tasks.primitives.transfer_plan`, but the last arm squares the body to ``goal_yaw``."""
    arm, reach = best_arm(frames, [pick_base, place_base])
    if reach <= REACH:
        return [(arm, squared_pick_place(frames[arm], body, place_base, goal_yaw, p))]
    first, _ = best_arm(frames, [pick_base, relay_base])
    second = next(a for a in frames if a != first)
    return [
        (first, pick_place_body(frames[first], body, relay_base, p, np.pi)),
        {first: [Ready()], second: squared_pick_place(frames[second], body, place_base, goal_yaw, p)},
    ]
