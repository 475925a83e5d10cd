"""Inter-process locks on files (POSIX ``flock``; no-ops where ``fcntl`` is missing)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["exclusive_lock"]


@contextmanager
def exclusive_lock(path: str | Path, busy_message: str | None = None) -> Iterator[None]:
    """Hold an exclusive lock on the file ``path`` (created if missing), waiting for it.

    Args:
        path: The lock file.
        busy_message: Printed to stderr when another process holds the lock, before
            waiting for it (so that a wait is never silent).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    with open(path, "a+b") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if busy_message:
                print(busy_message, file=sys.stderr, flush=True)
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
