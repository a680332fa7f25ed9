"""The task suite: each module registers one task of the report's rubric table."""

from sim.tasks.base import (
    CATEGORIES,
    MAX_SCORE,
    Expert,
    Instruction,
    Layout,
    RubricStep,
    SimError,
    Task,
    get_task,
    register,
    task_names,
)

# Importing a task module registers it.
from sim.tasks import (  # noqa: F401  isort: skip
    bean_pouring,
    block_sorting,
    charger_plugging,
    color_block_sorting,
    cup_grasping,
    cup_triangle_stacking,
    drawer_organization,
    earphone_sorting,
    flower_arranging,
    fruit_basket_placement,
    fruit_sorting,
    glasses_rack_placement,
    number_ordering,
    object_matching,
    object_to_basket,
    package_sorting,
    pot_lid_covering,
    ring_stacking,
    rope_tightening,
    seq_button_press,
    shape_sorting,
    spoon_in_bowl,
    switch_pressing,
    table_wiping,
    toy_basket_placement,
    water_pouring,
)
from sim.tasks.suites import SUITES, suite_missing, suite_names, suite_tasks  # noqa: E402

__all__ = [
    "CATEGORIES",
    "MAX_SCORE",
    "Expert",
    "Instruction",
    "Layout",
    "RubricStep",
    "SimError",
    "Task",
    "get_task",
    "SUITES",
    "register",
    "suite_missing",
    "suite_names",
    "suite_tasks",
    "task_names",
]
