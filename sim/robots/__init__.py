"""Robots: ``aloha`` (static bimanual ViperX) and ``mobile_aloha`` (the same arms on a mobile base)."""

from __future__ import annotations

from typing import Callable

import mujoco

from sim.errors import SimError
from sim.robots import aloha, mobile_aloha
from sim.robots.robot_info import ArmInfo, RobotInfo

_BUILDERS: dict[str, Callable[[], tuple[mujoco.MjSpec, RobotInfo]]] = {
    "aloha": aloha.build,
    "mobile_aloha": mobile_aloha.build,
}
_INFO: dict[str, RobotInfo] = {}


def robot_names() -> list[str]:
    return sorted(_BUILDERS)


def _builder(name: str) -> Callable[[], tuple[mujoco.MjSpec, RobotInfo]]:
    try:
        return _BUILDERS[name]
    except KeyError:
        raise SimError(f"unknown robot {name!r}; valid robots: {', '.join(robot_names())}") from None


def build_robot(name: str) -> tuple[mujoco.MjSpec, RobotInfo]:
    """A fresh spec with the robot, the floor, lights and cameras (no table: tasks add their fixtures)."""
    spec, info = _builder(name)()
    _INFO.setdefault(name, info)
    return spec, info


def get_robot(name: str) -> RobotInfo:
    """The robot's names and capabilities (builds its spec once to read them)."""
    if name not in _INFO:
        build_robot(name)
    return _INFO[name]


__all__ = ["ArmInfo", "RobotInfo", "build_robot", "get_robot", "robot_names"]
