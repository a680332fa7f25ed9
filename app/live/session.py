"""Connected browsers and the operator lock: one browser drives the robot, the others watch."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from app.errors import AppError


@dataclass
class ClientInfo:
    client_id: int
    connected_at: float = field(default_factory=time.time)
    label: str = ""

    def __post_init__(self) -> None:
        if not self.label:
            self.label = f"browser {self.client_id}"


class OperatorLock:
    """Who may command the robot. Free, or held by exactly one connected client.

    ``on_change(holder)`` listeners run after every change (holder is ``None`` when free), outside the lock,
    so they may call back into the lock.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None
        self._listeners: list[Callable[[int | None], None]] = []

    @property
    def holder(self) -> int | None:
        return self._holder

    def on_change(self, fn: Callable[[int | None], None]) -> None:
        self._listeners.append(fn)

    def _notify(self) -> None:
        holder = self._holder
        for fn in list(self._listeners):
            fn(holder)

    def take(self, client_id: int) -> None:
        with self._lock:
            if self._holder is not None and self._holder != client_id:
                raise AppError(
                    f"browser {self._holder} is operating the robot; it must release control first (you are browser {client_id})"
                )
            changed = self._holder != client_id
            self._holder = client_id
        if changed:
            self._notify()

    def release(self, client_id: int) -> bool:
        """Release if ``client_id`` holds the lock; returns whether it did."""
        with self._lock:
            if self._holder != client_id:
                return False
            self._holder = None
        self._notify()
        return True

    def require(self, client_id: int) -> None:
        holder = self._holder
        if holder != client_id:
            who = "nobody" if holder is None else f"browser {holder}"
            raise AppError(
                f"browser {client_id} does not hold the operator lock ({who} does); press 'Take control' first"
            )


class ClientRegistry:
    """Connected clients, keyed by viser's client id (any int in tests)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._clients: dict[int, ClientInfo] = {}

    def add(self, client_id: int) -> ClientInfo:
        with self._lock:
            info = self._clients.setdefault(client_id, ClientInfo(client_id))
        return info

    def remove(self, client_id: int) -> ClientInfo | None:
        with self._lock:
            return self._clients.pop(client_id, None)

    def ids(self) -> list[int]:
        with self._lock:
            return sorted(self._clients)

    def __contains__(self, client_id: int) -> bool:
        return client_id in self._clients

    def require(self, client_id: int) -> ClientInfo:
        try:
            return self._clients[client_id]
        except KeyError:
            raise AppError(f"unknown client {client_id}; connected: {self.ids()}") from None
