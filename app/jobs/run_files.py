"""What a job's processes leave in its run folder: the log, the trainer's ``status.json`` and
``metrics.jsonl``, checkpoints' steps; read from file tails only, so a long run stays cheap to follow."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any


def tail_lines(path: Path, n: int = 20, max_bytes: int = 64_000) -> list[str]:
    if not path.is_file():
        return []
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - max_bytes))
        data = f.read().decode(errors="replace")
    # tqdm and other progress output use carriage returns; show the last state of each line.
    lines = [line.rstrip("\r").rsplit("\r", 1)[-1] for line in data.split("\n")]
    return [line for line in lines if line.strip()][-n:]


_TQDM_STEP = re.compile(r"(\d+)/(\d+) \[")


def log_step(log_path: Path) -> int:
    """The step of the newest tqdm progress line in a log (the ACT trainer's bar; it writes its
    metrics through a buffered file, so ``metrics.jsonl`` trails the bar by some steps)."""
    for line in reversed(tail_lines(log_path, n=5, max_bytes=16_000)):
        found = _TQDM_STEP.findall(line)
        if found:
            return int(found[-1][0])
    return 0


def baseline_summary(log_path: Path) -> dict[str, Any] | None:
    """The JSON line ``policy.train.baseline`` prints after its final checkpoint, or None: that line is
    how a finished ACT run is told from a crashed one (it writes no status.json of its own)."""
    for line in reversed(tail_lines(log_path, n=10)):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and "checkpoint" in record and "steps" in record:
            return record
    return None


def last_step(run_dir: Path) -> int:
    """The newest ``step`` in metrics.jsonl (read from the file's tail only)."""
    path = run_dir / "metrics.jsonl"
    for line in reversed(tail_lines(path, n=5, max_bytes=16_000)):
        try:
            return int(json.loads(line)["step"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
    return 0


STATUS_FILE = "status.json"  # written by the trainer (policy.train.trainer.STATUS_FILE); by cancel() when killed


def write_json(path: Path, value: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(value))
    os.replace(tmp, path)


def read_status(run_dir: Path) -> dict[str, Any]:
    try:
        return json.loads((run_dir / STATUS_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def checkpoint_step(path: Path) -> int:
    try:
        return int(json.loads((path / "trainer.json").read_text())["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return int(path.name.rsplit("_", 1)[-1])
