"""A run's per-epoch log: ``log.jsonl`` and ``log.csv``, views of the checkpoint's log.

The training loop keeps every epoch's record in ``last.pt`` (``"log"``) and rewrites
both files from it after every checkpoint, each atomically, so that a killed run never
leaves a split or a doubled line: a log file lags the checkpoint by at most the epoch
being written, and the next write (or a resume) brings it level again.

``log.csv`` has one row per epoch and one column per key, in the order keys first
appear; a key an epoch lacks is an empty cell.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from fokd_pyg.files import atomic_write

__all__ = ["write_logs"]


def _csv_text(log: list[dict[str, Any]]) -> str:
    columns: dict[str, None] = {}
    for record in log:
        columns.update(dict.fromkeys(record))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    writer.writerows(log)
    return buffer.getvalue()


def write_logs(out: str | Path, log: list[dict[str, Any]]) -> None:
    """Write ``out/log.jsonl`` (one JSON object per epoch) and ``out/log.csv``."""
    out = Path(out)
    lines = "".join(json.dumps(record) + "\n" for record in log)
    with atomic_write(out / "log.jsonl") as f:
        f.write(lines.encode())
    with atomic_write(out / "log.csv") as f:
        f.write(_csv_text(log).encode())
