"""The app's root exception, and the set of exceptions the CLI reports as one line."""

from __future__ import annotations


class AppError(Exception):
    """Root exception of the ``app`` package."""


def user_errors() -> tuple[type[Exception], ...]:
    """Each package's root exception: bad input the user can fix, reported without a traceback."""
    errors: list[type[Exception]] = [AppError]
    for module, name in (("sim", "SimError"), ("collection", "CollectionError"), ("policy", "PolicyError")):
        try:
            errors.append(getattr(__import__(module), name))
        except (ImportError, AttributeError):
            pass
    return tuple(errors)
