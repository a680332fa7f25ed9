"""Thread priorities: the control loop must win the CPU over panels and background saves.

Linux keeps a nice value per thread, so background threads can lower their own priority; the
control thread stays at the process's. A smaller GIL switch interval lets the control thread take
the interpreter back quickly from a busy background thread.

Only work that holds no GIL of ours goes far behind: the save process (``collection.save_process``:
lerobot's writer, its encoder threads, the MCAP files) and the render processes it starts run at
``SAVE_NICE``, in a session of their own (the scheduler shares the CPU between sessions first, so a
browser in its own session would otherwise take what the studio's session leaves over; see
``collection.save_process.own_session``). Across processes a low priority costs the loop nothing; it
did within this one. When the save ran on a thread here, lowering that thread (and lerobot's encoder
threads, which inherit its nice value) got it preempted while it held this process's GIL, and the
control thread then waited behind it (priority inversion): 6, 5 and 9 overruns per save against 4,
3 and 3 at nice 0, in alternating runs of ``benchmarks/studio_save.py --record 30``.
"""

from __future__ import annotations

import os
import sys
import threading

CAMERA_NICE = 5  # live panels: behind the control loop
SAVE_NICE = 15  # the save's render processes: behind everything interactive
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


def favour_interactive_threads() -> None:
    sys.setswitchinterval(SWITCH_INTERVAL_S)
