"""Sorting objects onto patches of the table: the rubric check and the expert plan that colour and
shape sorting share (they differ in what is sorted and in each object's grasp symmetry)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping, Sequence

from sim import scene
from sim.tasks import predicates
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
    from sim.view import SimView

PATCH_SLACK = 0.005  # an object may overhang its patch by this much
STACK_SLACK = 0.01  # and rest this much above its own height (not on top of another object)


def placed_on_patches(
    view: "SimView",
    targets: Mapping[str, tuple[str, Sequence[float]]],  # rubric key -> (body, patch xy in the world)
    patch_half: float,
    object_height: float,
    scored: frozenset[str],
) -> set[str]:
    """The keys whose body lies released on its patch, and "retract" once every key has scored and
    both arms are home with empty hands."""
    z = scene.TABLE_HEIGHT
    done = {
        key
        for key, (body, xy) in targets.items()
        if predicates.placed_in(
            view, body, [*xy, z], [patch_half + PATCH_SLACK] * 2, max_height=object_height + STACK_SLACK
        )
    }
    bodies = [body for body, _ in targets.values()]
    if set(targets) <= (scored | done) and predicates.retracted(view, predicates.home_ee_base(view), bodies):
        done.add("retract")
    return done


def patch_sort_expert(
    moves: Sequence[tuple[str, Sequence[float], float]],  # (body, patch xy, grasp symmetry [rad]) in order
    relay_xy: Sequence[float],
    half_height: float,
    grasp: PickPlaceParams,
) -> PlannedExpert:
    """Each body moved onto its patch in turn (handed over at ``relay_xy`` when one arm does not reach
    both ends), then both arms home."""
    z = scene.TABLE_HEIGHT

    def plan(view: "SimView"):
        frames = arm_frames(view)
        relay = base_point(view, [*relay_xy, z + half_height])
        steps = []
        for body, xy, symmetry in moves:
            target = base_point(view, [*xy, z + half_height])
            pick_at = base_point(view, view.body_pos(body))
            steps += transfer_plan(frames, body, pick_at, target, relay, grasp, symmetry)
        return with_retreats([ready_both(), *steps, home_both()])

    return PlannedExpert(plan)
