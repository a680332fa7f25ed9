"""Crash safety for saving one episode: an undo journal around LeRobot's non-atomic writes.

lerobot 0.4.4 writes an episode in several steps (data parquet, videos moved in, ``meta/info.json``
rewritten in place, episode metadata parquet, stats, tasks) and only closes the parquet writers at
``finalize()``. A process killed inside that sequence can leave ``info.json`` counting an episode
whose files are truncated, and then nothing in the dataset loads. The recorder therefore:

1. ``begin``: copies the small metadata files into ``.wall_journal/`` and lists the files that
   already exist, then writes ``pending.json`` (atomically) naming the episode being saved (and the
   ``collection.pending`` file it comes from, which the recorder deletes after the commit);
2. lets lerobot save the episode and ``finalize()`` it (every episode goes to new files, so earlier
   episodes' files are never rewritten);
3. writes the MCAP file and then ``meta/wall_annotations.json`` — the commit record;
4. ``commit``: deletes the journal.

``recover`` runs whenever a dataset is opened: a journal whose episode made it into the annotations
is simply deleted; otherwise the save is undone — metadata restored, the episode's new files removed.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

from collection.atomic import write_bytes_atomic, write_json_atomic

JOURNAL_DIR = ".wall_journal"
PENDING = "pending.json"
# lerobot rewrites these in place; they are small, so we keep whole copies.
BACKED_UP = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")
# lerobot (and the MCAP writer) only ever add new files under these during a save.
TRACKED = ("data", "videos", "images", "meta/episodes", "mcap")


def _files_under(root: Path) -> list[str]:
    out = []
    for top in TRACKED:
        base = root / top
        if base.is_dir():
            out += [p.relative_to(root).as_posix() for p in base.rglob("*") if p.is_file() or p.is_symlink()]
    return sorted(out)


def _top_level(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir()) if root.is_dir() else []


def begin(root: Path, episode_index: int, source: str | None = None) -> None:
    journal = root / JOURNAL_DIR
    shutil.rmtree(journal, ignore_errors=True)
    (journal / "meta").mkdir(parents=True)
    present = [rel for rel in BACKED_UP if (root / rel).is_file()]
    for rel in present:
        write_bytes_atomic(journal / rel, (root / rel).read_bytes())
    write_json_atomic(
        journal / PENDING,
        {
            "episode_index": episode_index,
            "source": source,
            "backed_up": present,
            "files": _files_under(root),
            "top_level": _top_level(root),
        },
    )


def commit(root: Path) -> None:
    shutil.rmtree(root / JOURNAL_DIR, ignore_errors=True)


def pending_episode(root: Path) -> int | None:
    record = read(root)
    return record["episode_index"] if record else None


def read(root: Path) -> dict | None:
    """The record of the save in progress (``episode_index``, ``source``...), or None."""
    path = root / JOURNAL_DIR / PENDING
    return json.loads(path.read_text()) if path.is_file() else None


def recover(root: Path, committed: Callable[[int], bool]) -> str | None:
    """Finish or undo an interrupted save; returns what was done, or None if nothing was pending."""
    journal = root / JOURNAL_DIR
    if not journal.exists():
        return None
    pending_path = journal / PENDING
    if not pending_path.is_file():  # killed inside ``begin``: lerobot had not been touched yet
        commit(root)
        return None
    pending = json.loads(pending_path.read_text())
    index = int(pending["episode_index"])
    if committed(index):
        commit(root)
        return f"episode {index} had been saved; removed its journal"
    _undo(root, journal, pending)
    commit(root)
    return f"rolled back the interrupted save of episode {index}"


def _undo(root: Path, journal: Path, pending: dict) -> None:
    for rel in BACKED_UP:
        if rel in pending["backed_up"]:
            write_bytes_atomic(root / rel, (journal / rel).read_bytes())
        else:
            (root / rel).unlink(missing_ok=True)
    before = set(pending["files"])
    for rel in _files_under(root):
        if rel not in before:
            (root / rel).unlink()
    for top in TRACKED:
        _remove_empty_dirs(root / top)
    # lerobot encodes each video in a ``tempfile.mkdtemp(dir=root)`` folder.
    for name in set(_top_level(root)) - set(pending["top_level"]):
        if name.startswith("tmp") and (root / name).is_dir():
            shutil.rmtree(root / name, ignore_errors=True)


def _remove_empty_dirs(base: Path) -> None:
    if not base.is_dir():
        return
    for d in sorted((p for p in base.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
        if not any(d.iterdir()):
            d.rmdir()
