"""What every panel gets: the browser it draws into, the studio, and a guard for callbacks."""

from __future__ import annotations

import functools
import traceback
from dataclasses import dataclass
from typing import Any, Callable

from app.errors import AppError


def user_message(exc: BaseException) -> str:
    """One line for a notification; expected errors carry their own message, others get their type."""
    from app.errors import user_errors

    if isinstance(exc, user_errors()):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


@dataclass
class PanelContext:
    client: Any  # viser.ClientHandle
    studio: Any  # app.studio.Studio

    @property
    def client_id(self) -> int:
        return int(self.client.client_id)

    def notify(self, title: str, body: str, color: str | None = None, seconds: float | None = 6.0) -> None:
        try:
            self.client.add_notification(title, body, color=color, auto_close_seconds=seconds)
        except Exception:  # noqa: BLE001 - the browser may be gone already
            pass

    def guard(self, fn: Callable[..., Any]) -> Callable[..., None]:
        """Wrap a GUI callback: any exception becomes a red notification, never a dead server thread."""

        @functools.wraps(fn)
        def wrapped(*args: Any, **kwargs: Any) -> None:
            try:
                fn(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - every callback failure is shown, none propagates
                if not isinstance(exc, AppError):
                    traceback.print_exc()
                self.notify("Error", user_message(exc), color="red", seconds=10.0)

        return wrapped

    def user_guard(self, fn: Callable[..., Any]) -> Callable[..., None]:
        """Like :meth:`guard`, but ignores events the server caused itself (viser runs ``on_update``
        callbacks when code assigns ``.value``; those events carry no client)."""
        guarded = self.guard(fn)

        def wrapped(event: Any) -> None:
            if getattr(event, "client_id", None) is None:
                return
            guarded(event)

        return wrapped

    def refresh_guard(self, fn: Callable[..., Any]) -> Callable[..., None]:
        """For periodic refreshes: failures are printed once per distinct message, not spammed."""
        seen: set[str] = set()

        @functools.wraps(fn)
        def wrapped(*args: Any, **kwargs: Any) -> None:
            try:
                fn(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001
                msg = user_message(exc)
                if msg not in seen:
                    seen.add(msg)
                    traceback.print_exc()

        return wrapped
