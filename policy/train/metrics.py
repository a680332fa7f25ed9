"""Training metrics as JSON lines: ``RUN_DIR/metrics.jsonl``, one object per logged step.

Every record has ``step`` (optimizer steps completed, 1-based) and ``time`` (Unix seconds). After
a crash, steps logged past the last checkpoint are redone on resume, so :func:`truncate_after`
drops them first and the file then reads as one uninterrupted run.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

METRICS_FILE = "metrics.jsonl"


def _jsonable(value: Any) -> Any:
    """Plain floats (NaN/inf as None: JSON has no spelling for them)."""
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class MetricsWriter:
    """Appends one line per record and flushes it, so a reader (the browser) sees it at once."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = self.path.open("a", encoding="utf-8")

    def write(self, record: Mapping[str, Any]) -> None:
        if "step" not in record:
            raise ValueError("a metrics record needs a 'step' field")
        self._file.write(json.dumps({k: _jsonable(v) for k, v in record.items()}) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> MetricsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_metrics(path: str | Path) -> Iterator[dict[str, Any]]:
    """Records in file order; a torn last line (the writer was killed mid-write) is skipped."""
    path = Path(path)
    if not path.is_file():
        return
    with path.open(encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(record, dict) and "step" in record:
                yield record


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    return list(iter_metrics(path))


def truncate_after(path: str | Path, step: int) -> int:
    """Keep only records with ``step <= step`` (atomically rewritten); returns how many were dropped."""
    path = Path(path)
    if not path.is_file():
        return 0
    records = read_metrics(path)
    kept = [r for r in records if int(r["step"]) <= step]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in kept), encoding="utf-8")
    os.replace(tmp, path)
    return len(records) - len(kept)


def loss_series(records: list[dict[str, Any]], key: str) -> tuple[list[int], list[float]]:
    """(steps, values) of one metric over the records that have it."""
    pairs = [(int(r["step"]), float(r[key])) for r in records if r.get(key) is not None]
    return [p[0] for p in pairs], [p[1] for p in pairs]
