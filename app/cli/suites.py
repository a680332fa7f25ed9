"""``--suite NAME`` beside ``--task``: a named suite of the report's tasks (``sim.tasks.suites``) expands
to its tasks that this sim has, in the report's order, after any ``--task`` given."""

from __future__ import annotations

from app.errors import AppError


def tasks_of(tasks: list[str] | None, suites: list[str] | None) -> tuple[str, ...]:
    """``--task`` values then every ``--suite``'s tasks, each once; an unknown suite is an AppError."""
    import sim
    from sim.errors import SimError

    names = list(tasks or ())
    for suite in suites or ():
        try:
            names += sim.suite_tasks(suite)
        except SimError as exc:
            raise AppError(str(exc)) from None
    return tuple(dict.fromkeys(names))


def describe_suites() -> list[dict]:
    """Each suite: its report tasks, those this sim has and those it lacks."""
    import sim

    return [{"suite": s, "tasks": sim.suite_tasks(s), "missing": sim.suite_missing(s)} for s in sim.suite_names()]
