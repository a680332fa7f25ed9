"""Safe user-given names: the one rule for dataset, job, camera and file names that must not escape
their folder (the app's names go through here too).

A name is one path component of letters, digits, ``.``, ``_`` and ``-``, starting with a letter or
digit (so ``.``, ``..`` and hidden names are impossible), with no ``..`` anywhere, and at most
64 characters long. :func:`safe_child` also refuses a name that resolves outside its folder.
Every refusal says ``invalid <what> <name>`` and what is wrong with it.
"""

from __future__ import annotations

import re
from pathlib import Path

from collection.errors import CollectionError

MAX_NAME_LEN = 64
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_RULE = f"1-{MAX_NAME_LEN} letters, digits, '.', '_' or '-', starting with a letter or digit"


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` unchanged if it is safe; else raise :class:`CollectionError` naming the problem."""
    if not isinstance(name, str):
        raise CollectionError(f"invalid {what}: must be a string, got {type(name).__name__}")
    if name == "":
        raise CollectionError(f"invalid {what}: it is empty; use {_RULE}")
    if "/" in name or "\\" in name:
        raise CollectionError(f"invalid {what} {name!r}: it contains a path separator; use {_RULE}")
    if ".." in name:
        raise CollectionError(f"invalid {what} {name!r}: it contains '..'; use {_RULE}")
    if len(name) > MAX_NAME_LEN:
        raise CollectionError(
            f"invalid {what} {name[:20]!r}...: it is {len(name)} characters long; at most {MAX_NAME_LEN}"
        )
    if not _NAME_RE.fullmatch(name):
        bad = sorted({c for c in name if not (c.isascii() and (c.isalnum() or c in "._-"))})
        detail = f"characters {bad!r} are not allowed" if bad else "it must start with a letter or digit"
        raise CollectionError(f"invalid {what} {name!r}: {detail}; use {_RULE}")
    return name


def safe_child(base: str | Path, name: str, what: str = "name") -> Path:
    """``base / name`` after checking ``name``; the result is guaranteed to lie inside ``base``."""
    check_name(name, what)
    base = Path(base).resolve()
    path = (base / name).resolve()
    # A symlink named ``name`` could still point elsewhere; refuse it rather than follow it out.
    if path.parent != base:
        raise CollectionError(f"invalid {what} {name!r}: it resolves to {path}, outside {base}")
    return path
