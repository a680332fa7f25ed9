"""Thread priorities: the control loop must win the CPU over panels and background saves.

Linux keeps a nice value per thread, so background threads lower their own priority; the control
thread stays at the process's. A smaller GIL switch interval lets the control thread take the
interpreter back quickly from a busy background thread.
"""

from __future__ import annotations

import os
import sys
import threading

CAMERA_NICE = 5  # live panels: behind the control loop
SAVE_NICE = 15  # rendering + encoding saved episodes: behind everything interactive
SWITCH_INTERVAL_S = 0.001  # CPython's default is 5 ms


def lower_current_thread(nice: int) -> None:
    """Raise the calling thread's nice value by ``nice`` (never fails the caller)."""
    if not hasattr(os, "setpriority"):
        return
    tid = threading.get_native_id()
    try:
        current = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, current + nice))
    except OSError:
        pass


_lowered: set[int] = set()


def lower_once(nice: int) -> None:
    """:func:`lower_current_thread`, once per thread (for callbacks that run on someone else's thread)."""
    tid = threading.get_native_id()
    if tid not in _lowered:
        _lowered.add(tid)
        lower_current_thread(nice)


def favour_interactive_threads() -> None:
    sys.setswitchinterval(SWITCH_INTERVAL_S)
