"""Simulated robots, the 26-D action interface, the mink controller, tasks with rubrics, scripted experts."""

import os

# Offscreen rendering must pick its GL backend before mujoco is first imported (EGL works headless here).
os.environ.setdefault("MUJOCO_GL", "egl")

from sim import action_space, rotations, scene  # noqa: E402
from sim.chunk_executor import ChunkExecutor, ExecutorLimits  # noqa: E402
from sim.controller import Controller, ControllerConfig  # noqa: E402
from sim.env import Env, make_env  # noqa: E402
from sim.robots import RobotInfo, get_robot, robot_names  # noqa: E402
from sim.rubric import RubricEvent, RubricTracker  # noqa: E402
from sim.safety import Fault, SafetyLimits, hold_target, limits_for  # noqa: E402
from sim.tasks import Expert, Instruction, Layout, RubricStep, SimError, Task, get_task, task_names  # noqa: E402
from sim.view import SimView  # noqa: E402

__all__ = [
    "ChunkExecutor",
    "ExecutorLimits",
    "Fault",
    "SafetyLimits",
    "hold_target",
    "limits_for",
    "Controller",
    "ControllerConfig",
    "Env",
    "Expert",
    "Instruction",
    "Layout",
    "RobotInfo",
    "RubricEvent",
    "RubricStep",
    "RubricTracker",
    "SimError",
    "SimView",
    "Task",
    "action_space",
    "get_robot",
    "get_task",
    "make_env",
    "robot_names",
    "rotations",
    "scene",
    "task_names",
]
