"""The app's root exception, the set of exceptions the CLI reports as one line, and the app's side of
name safety (``collection.names``' one rule, raising :class:`AppError`)."""

from __future__ import annotations

from pathlib import Path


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


def check_name(name: str, what: str) -> str:
    """:func:`collection.names.check_name` (a user-given folder name that cannot leave its parent), as AppError."""
    from collection.errors import CollectionError
    from collection.names import check_name as check

    try:
        return check(name, what)
    except CollectionError as exc:
        raise AppError(str(exc)) from None


def safe_child(root: str | Path, name: str, what: str) -> Path:
    """:func:`collection.names.safe_child` (``root / name``, guaranteed inside ``root``), as AppError."""
    from collection.errors import CollectionError
    from collection.names import safe_child as child

    try:
        return child(root, name, what)
    except CollectionError as exc:
        raise AppError(str(exc)) from None
