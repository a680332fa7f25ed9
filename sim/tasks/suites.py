"""Named task suites of the report, for evaluation and multi-task training (``--suite NAME``).

``zero-shot`` is the report's zero-shot suite (12 seen + 5 unseen tasks); ``finetune-19`` and its
``multitask-10`` / ``multitask-5`` / ``multitask-1`` subsets are the multi-task scaling study's task sets.
A suite lists the report's tasks by registry name; ``suite_tasks`` returns those this sim has, so a
suite keeps working while tasks are still being added (``suite_missing`` says which are not).
"""

from __future__ import annotations

from sim.tasks.base import SimError, task_names

_MULTITASK_5 = ("cup_grasping", "package_sorting", "block_sorting", "switch_pressing", "flower_arranging")
_MULTITASK_10 = _MULTITASK_5 + (
    "table_setting",
    "charger_plugging",
    "fruit_sorting",
    "number_ordering",
    "paper_shredding",
)
SUITES: dict[str, tuple[str, ...]] = {
    "zero-shot": (
        "block_sorting",
        "fruit_sorting",
        "number_ordering",
        "switch_pressing",
        "ring_stacking",
        "cup_grasping",
        "towel_folding",
        "table_setting",
        "paper_shredding",
        "charger_plugging",
        "flower_arranging",
        "package_sorting",  # the 12 seen tasks; then the 5 unseen ones
        "toy_basket_placement",
        "rope_tightening",
        "bean_pouring",
        "table_wiping",
        "pot_lid_covering",
    ),
    "finetune-19": _MULTITASK_10
    + (
        "cup_triangle_stacking",
        "spoon_in_bowl",
        "glasses_rack_placement",
        "ring_stacking",
        "color_block_sorting",
        "water_pouring",
        "power_cord_plugging",
        "object_to_basket",
        "pencil_case_packing",
    ),
    "multitask-10": _MULTITASK_10,
    "multitask-5": _MULTITASK_5,
    "multitask-1": ("cup_grasping",),
}


def suite_names() -> list[str]:
    return list(SUITES)


def _suite(name: str) -> tuple[str, ...]:
    try:
        return SUITES[name]
    except KeyError:
        raise SimError(f"unknown suite {name!r}; valid suites: {', '.join(SUITES)}") from None


def suite_tasks(name: str) -> list[str]:
    """The suite's tasks that exist in this sim, in the report's order."""
    have = set(task_names())
    return [t for t in _suite(name) if t in have]


def suite_missing(name: str) -> list[str]:
    """The suite's tasks the report has and this sim does not (yet)."""
    have = set(task_names())
    return [t for t in _suite(name) if t not in have]
