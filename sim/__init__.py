"""Simulated robots, the 26-D action interface, the mink controller, tasks with rubrics, scripted experts.

The names below load on first use (``sim.make_env``, ``from sim import Env``), so ``import sim`` and
``import sim.env_defaults`` do not import mujoco: an entry point can call
:func:`sim.env_defaults.configure_environment` (which picks mujoco's GL backend) before it does.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "action_space": "sim.action_space",
    "rotations": "sim.rotations",
    "scene": "sim.scene",
    "ChunkExecutor": "sim.chunk_executor",
    "ExecutorLimits": "sim.chunk_executor",
    "Controller": "sim.controller",
    "ControllerConfig": "sim.controller",
    "Env": "sim.env",
    "make_env": "sim.env",
    "RobotInfo": "sim.robots",
    "get_robot": "sim.robots",
    "robot_names": "sim.robots",
    "RubricEvent": "sim.rubric",
    "RubricTracker": "sim.rubric",
    "Fault": "sim.safety",
    "SafetyLimits": "sim.safety",
    "hold_target": "sim.safety",
    "limits_for": "sim.safety",
    "Expert": "sim.tasks",
    "Instruction": "sim.tasks",
    "Layout": "sim.tasks",
    "RubricStep": "sim.tasks",
    "SimError": "sim.tasks",
    "Task": "sim.tasks",
    "get_task": "sim.tasks",
    "task_names": "sim.tasks",
    "CATEGORIES": "sim.tasks",
    "SUITES": "sim.tasks",
    "suite_names": "sim.tasks",
    "suite_tasks": "sim.tasks",
    "suite_missing": "sim.tasks",
    "SimView": "sim.view",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name, f"sim.{name}")  # else a submodule, as once ``import sim`` imported them all
    try:
        loaded = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        raise AttributeError(f"module 'sim' has no attribute {name!r}") from None
    value = loaded if module == f"sim.{name}" else getattr(loaded, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
