"""A one-value mailbox between threads: writers overwrite, readers wait for something newer."""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class Latest(Generic[T]):
    """Holds the most recent value and a version counter; stale values are dropped, never queued."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self.version = 0

    def put(self, value: T) -> None:
        with self._cond:
            self._value = value
            self.version += 1
            self._cond.notify_all()

    def get(self) -> tuple[int, T | None]:
        with self._cond:
            return self.version, self._value

    def wait_newer(self, version: int, timeout: float) -> tuple[int, T | None]:
        """Block until the version exceeds ``version`` (or ``timeout``); returns (version, value)."""
        with self._cond:
            self._cond.wait_for(lambda: self.version > version, timeout)
            return self.version, self._value
