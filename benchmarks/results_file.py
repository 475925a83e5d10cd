"""What every benchmark results file carries and how it is written: the commit label of
the code that produced it, and an atomic JSON write."""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fokd_pyg.files import atomic_write

__all__ = ["commit_label", "provenance", "write_json"]

REPO = Path(__file__).resolve().parent.parent


def commit_label(paths: tuple[str, ...] = ("fokd_pyg", "benchmarks")) -> str:
    """The short ``HEAD`` commit, with ``+dirty`` when tracked files under ``paths`` have
    uncommitted changes; outside a git checkout (an exported tree) ``$FOKD_COMMIT`` (or
    ``unknown``) followed by `` (exported tree)``."""
    git = ["git", "-C", str(REPO)]
    try:
        head = subprocess.run([*git, "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True)  # fmt: skip
        dirty = subprocess.run([*git, "status", "--porcelain", "-uno", "--", *paths],
                               capture_output=True, text=True, check=True)  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return os.environ.get("FOKD_COMMIT", "unknown") + " (exported tree)"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def provenance(argv: list[str] | None = None) -> dict[str, Any]:
    """When, from which code and by which command a result was made: ``date`` (UTC),
    ``commit`` (:func:`commit_label`), ``command`` (``python`` and ``argv``, by default
    this process's)."""
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": commit_label(),
        "command": " ".join(["python", *(sys.argv if argv is None else argv)]),
    }


def write_json(
    path: Path, payload: Any, indent: int = 2, default: Callable[[Any], Any] | None = None
) -> None:
    """``payload`` as JSON with a final newline at ``path``, its folder made when missing,
    written atomically: an interrupted write never replaces an earlier result.
    ``default`` converts what JSON cannot hold (as in :func:`json.dumps`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as f:
        f.write((json.dumps(payload, indent=indent, default=default) + "\n").encode())
