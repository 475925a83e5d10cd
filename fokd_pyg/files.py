"""Files on disk: atomic writes, locks, content digests and fingerprints of input files.

Every file the library writes (checkpoints, caches, scene files, plots) goes through
:func:`atomic_write`, so that an interrupted write never leaves a half-written file
under the final name. Every cache key that depends on input files uses
:func:`files_fingerprint`, which hashes their bytes, so that an edited file is seen as
changed whatever its size and modification time.
"""

from __future__ import annotations

import errno
import hashlib
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "LockHeld",
    "OutputError",
    "atomic_write",
    "exclusive_lock",
    "file_digest",
    "files_fingerprint",
]

_BLOCK = 1 << 20
#: ``(path, size, mtime, ctime, inode) -> digest``: a file is read once per process while
#: it stays the same file (``ctime`` changes on every write, whatever ``mtime`` says).
_DIGESTS: dict[tuple[str, int, int, int, int], str] = {}


class OutputError(OSError):
    """A file could not be written: the disk is full, the folder is read-only, ..."""


def _describe(exc: OSError, path: Path) -> str:
    reason = {
        errno.ENOSPC: "no space left on the device",
        errno.EROFS: "the file system is read-only",
        errno.EACCES: "permission denied",
        errno.EDQUOT: "disk quota exceeded",
    }.get(exc.errno or 0, exc.strerror or str(exc))
    return f"cannot write {path}: {reason}"


@contextmanager
def atomic_write(path: str | os.PathLike[str], mode: int = 0o644) -> Iterator[BinaryIO]:
    """Write ``path`` through a temporary file in its folder, renamed into place on success.

    Yields a binary file object. On any error the temporary file is removed and ``path``
    keeps its old content (or stays absent); an ``OSError`` while writing (disk full,
    read-only folder) is raised as :class:`OutputError` naming ``path``.

    Example::

        with atomic_write("out/last.pt") as f:
            torch.save(payload, f)
    """
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
        os.chmod(tmp, mode)
        os.replace(tmp, path)
        tmp = None
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(exc.errno, _describe(exc, path)) from exc
    except RuntimeError as exc:
        # torch.save reports a failed write as a RuntimeError from its zip writer
        if "unexpected pos" in str(exc) or "PytorchStreamWriter" in str(exc):
            raise OutputError(errno.EIO, f"cannot write {path}: {exc}") from exc
        raise
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-1 of a file's bytes (read once per process while the file is unchanged)."""
    path = Path(path)
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    cached = _DIGESTS.get(key)
    if cached is not None:
        return cached
    digest = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_BLOCK), b""):
            digest.update(block)
    _DIGESTS[key] = digest.hexdigest()
    return _DIGESTS[key]


def files_fingerprint(paths: Iterable[Path], root: Path | None = None) -> str:
    """One SHA-1 over the names (relative to ``root`` when given) and byte digests of
    ``paths``, in the order given; a missing file contributes its name and ``-``."""
    digest = hashlib.sha1()
    for path in paths:
        name = str(path.relative_to(root)) if root is not None else path.name
        content = file_digest(path) if path.exists() else "-"
        digest.update(f"{name}\0{content}\n".encode())
    return digest.hexdigest()


class LockHeld(RuntimeError):
    """Another process holds a lock taken with ``wait=False``.

    Attributes:
        path: The lock file.
        holder: What the holder wrote into it (``pid ... : command``), or ``""``.
    """

    def __init__(self, path: Path, holder: str, message: str | None = None) -> None:
        who = holder or "another process (it left no pid)"
        super().__init__(message or f"{path} is locked by {who}")
        self.path, self.holder = path, holder


def _holder_line() -> str:
    return f"pid {os.getpid()}: {' '.join(sys.argv) or sys.executable}"


@contextmanager
def exclusive_lock(
    path: str | Path, busy_message: str | None = None, wait: bool = True
) -> Iterator[None]:
    """Hold an exclusive lock on the file ``path`` (created if missing).

    The holder writes ``pid <pid>: <command line>`` into the file, so that a process
    refused the lock can name it.

    Args:
        path: The lock file.
        busy_message: With ``wait``: printed to stderr when another process holds the
            lock, before waiting for it (so that a wait is never silent). Without:
            the message of the :class:`LockHeld` raised, ``{holder}`` replaced by the
            holder's line.
        wait: Wait for the lock (True) or raise :class:`LockHeld` at once (False).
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
            if not wait:
                handle.seek(0)
                holder = handle.read(4096).decode(errors="replace").strip()
                who = holder or "another process (it left no pid)"
                message = busy_message.format(holder=who) if busy_message else None
                raise LockHeld(path, holder, message) from None
            if busy_message:
                print(busy_message, file=sys.stderr, flush=True)
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(_holder_line().encode() + b"\n")
            handle.flush()
            yield
        finally:
            handle.seek(0)
            handle.truncate()
            handle.flush()
            fcntl.flock(handle, fcntl.LOCK_UN)
