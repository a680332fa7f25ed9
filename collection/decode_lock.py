"""One process-wide lock around LeRobot video decoding.

lerobot caches one torchcodec decoder per video file for the whole process, and a decoder used from two
threads at once aborts the process (SIGABRT, not an exception). In the studio a review slider's callback
can overlap an opening episode's first frame, two browsers can review the same episode, and a replay
rollout can decode beside them; every in-process decode takes this lock.
"""

from __future__ import annotations

import threading

VIDEO_DECODE_LOCK = threading.Lock()
