"""What every task provides: a seeded layout, its objects, instructions, the report's rubric and an expert.

A task is one file under ``sim/tasks/`` holding one ``Task`` subclass, registered with ``@register``.
Rubric steps come verbatim from the report's appendix table (points sum to 10); task progress is
``score / 10 * 100``. Steps are latched: once a predicate holds, the step stays scored, as a human
judge scores a real-robot trial step by step.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from sim.errors import SimError

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from sim.view import SimView

MAX_SCORE = 10.0
# The report's five task dimensions (appendix tables' "Cat." column).
CATEGORIES = ("semantic", "rigid", "deformable", "fine-grained", "long-horizon")


@dataclass(frozen=True)
class RubricStep:
    key: str  # stable identifier, e.g. "place_red"
    points: float
    description: str  # the report's wording, e.g. "correct tray"


@dataclass(frozen=True)
class Instruction:
    goal: str  # goal-level instruction
    steps: tuple[str, ...]  # step-level sub-instructions, in order
    paraphrases: tuple[str, ...] = ()  # alternative wordings of ``goal``


@dataclass
class Layout:
    """A sampled, seeded arrangement of the task's objects; ``params`` is JSON-serialisable."""

    seed: int
    params: dict[str, Any] = field(default_factory=dict)


class Expert(abc.ABC):
    """A scripted policy that acts only through the 26-D interface."""

    @abc.abstractmethod
    def act(self, view: "SimView") -> np.ndarray:
        """Return the (26,) action for this control tick."""

    @property
    def done(self) -> bool:
        return False


class Task(abc.ABC):
    name: ClassVar[str]  # registry key, snake_case
    title: ClassVar[str]  # the report's name, e.g. "Block Sorting"
    category: ClassVar[str]  # one of CATEGORIES, as the report classes the task
    description: ClassVar[str]
    robots: ClassVar[tuple[str, ...]] = ("aloha", "mobile_aloha")
    steps: ClassVar[tuple[RubricStep, ...]]
    max_steps: ClassVar[int] = 600  # control ticks before an episode times out

    @abc.abstractmethod
    def sample_layout(self, seed: int) -> Layout: ...

    @abc.abstractmethod
    def build(self, spec: "mujoco.MjSpec", layout: Layout) -> None:
        """Add this task's objects (and table/fixtures) to ``spec.worldbody``."""

    @abc.abstractmethod
    def instruction(self, layout: Layout) -> Instruction: ...

    @abc.abstractmethod
    def evaluate(self, view: "SimView", layout: Layout, scored: frozenset[str]) -> set[str]:
        """Keys of the rubric steps whose predicates hold now (given those already scored)."""

    @abc.abstractmethod
    def expert(self, layout: Layout) -> Expert: ...

    @classmethod
    def step(cls, key: str) -> RubricStep:
        for s in cls.steps:
            if s.key == key:
                return s
        raise SimError(f"task {cls.name!r} has no rubric step {key!r}; valid: {[s.key for s in cls.steps]}")


_REGISTRY: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    total = sum(s.points for s in cls.steps)
    if abs(total - MAX_SCORE) > 1e-6:
        raise SimError(f"task {cls.name!r}: rubric points sum to {total}, expected {MAX_SCORE}")
    if getattr(cls, "category", None) not in CATEGORIES:
        raise SimError(f"task {cls.name!r}: category {getattr(cls, 'category', None)!r} is not one of {CATEGORIES}")
    _REGISTRY[cls.name] = cls
    return cls


def task_names() -> list[str]:
    return sorted(_REGISTRY)


def get_task(name: str) -> Task:
    try:
        return _REGISTRY[name]()
    except KeyError:
        raise SimError(f"unknown task {name!r}; valid tasks: {', '.join(task_names())}") from None
