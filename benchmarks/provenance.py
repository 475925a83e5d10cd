"""Which code a benchmark result came from: the commit label every results file records."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

__all__ = ["commit_label"]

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
