"""Tracks a task's rubric over an episode: which step scored at which frame, and task progress."""

from __future__ import annotations

from dataclasses import dataclass, field

from sim.tasks.base import MAX_SCORE, Layout, Task


@dataclass
class RubricEvent:
    key: str
    points: float
    frame: int
    time: float


@dataclass
class RubricTracker:
    task: Task
    layout: Layout
    events: list[RubricEvent] = field(default_factory=list)

    @property
    def scored(self) -> frozenset[str]:
        return frozenset(e.key for e in self.events)

    @property
    def score(self) -> float:
        return sum(e.points for e in self.events)

    @property
    def progress(self) -> float:
        """Task progress in percent, as in the report."""
        return 100.0 * self.score / MAX_SCORE

    @property
    def success(self) -> bool:
        return len(self.events) == len(self.task.steps)

    def update(self, view, frame: int) -> list[RubricEvent]:
        """Evaluate predicates; latch and return the steps newly scored at ``frame``."""
        new = self.task.evaluate(view, self.layout, self.scored) - self.scored
        # Deterministic order: the rubric's own order.
        out = [RubricEvent(s.key, s.points, frame, float(view.time)) for s in self.task.steps if s.key in new]
        self.events.extend(out)
        return out

    def timeline(self) -> list[dict]:
        return [e.__dict__.copy() for e in self.events]
