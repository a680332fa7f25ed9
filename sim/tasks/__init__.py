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
    block_sorting,
    color_block_sorting,
    cup_grasping,
    earphone_sorting,
    fruit_sorting,
    pot_lid_covering,
    ring_stacking,
    seq_button_press,
    spoon_in_bowl,
    switch_pressing,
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
