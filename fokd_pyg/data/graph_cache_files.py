"""The files of the graph cache of :class:`~fokd_pyg.data.dataset.SceneGraphDataset`.

* :func:`cache_folder_name`: the cache's folder ``<source name>-<hash>`` under the root,
  ``hash`` the first 12 hex digits of the SHA-1 of the key ``json({source:
  source.cache_key(), graph: build_graph arguments, defaults included, schema:
  SCHEMA_VERSION})`` (keys sorted), and that key as it was hashed;
* :data:`MANIFEST`: the name of the folder's ``manifest.json`` (the key, the graph count
  and every shard's range, byte size and SHA-1);
* :func:`atomic_write_bytes`: a file written to a temporary file beside it and moved into
  place with ``os.replace``;
* :func:`cache_lock`: the ``flock`` on ``root/.<folder>.lock`` that opening a cache
  holds, or none on a read-only file system when the cache is complete;
* :func:`mmap_threshold`: the cache size above which shards are read on access instead
  of loaded (also the teacher cache's, :mod:`fokd_pyg.distill.teacher_cache`);
* :func:`read_shard`: one shard file, checked against its manifest entry and decoded.

The shards themselves, and how a cache is opened, checked and built:
:mod:`fokd_pyg.data.dataset`.
"""

from __future__ import annotations

import errno
import hashlib
import inspect
import io
import json
import os
import re
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import torch

from fokd_pyg.data.shard_codec import SCHEMA_VERSION, DecodedShard, decode_shard
from fokd_pyg.data.shard_file import file_backed
from fokd_pyg.data.source import SceneSource
from fokd_pyg.files import OutputError, atomic_write, exclusive_lock
from fokd_pyg.graph import build_graph

__all__ = [
    "MANIFEST",
    "atomic_write_bytes",
    "cache_folder_name",
    "cache_lock",
    "mmap_threshold",
    "read_shard",
]

#: The manifest file in a cache folder.
MANIFEST = "manifest.json"


def cache_folder_name(source: SceneSource, graph_kwargs: dict[str, Any]) -> tuple[str, dict]:
    """``(folder name, hashed key)`` of the cache for ``source`` and graph arguments."""
    bound = inspect.signature(build_graph).bind(None, **graph_kwargs)
    bound.apply_defaults()
    kwargs = {k: v for k, v in bound.arguments.items() if k != "scene"}
    key = {"source": source.cache_key(), "graph": kwargs, "schema": SCHEMA_VERSION}
    text = json.dumps(key, sort_keys=True, default=str)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", str(source.name)).strip("._-")[-60:] or "source"
    return f"{name}-{digest}", json.loads(text)


def mmap_threshold() -> int:
    """Cache size in bytes above which the shards are memory-mapped by default:
    ``$FOKD_MMAP_BYTES``, else a quarter of the machine's physical memory."""
    env = os.environ.get("FOKD_MMAP_BYTES")
    if env:
        return int(env)
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 4
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 4 << 30


def atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Write ``payload`` to ``path`` atomically (:func:`~fokd_pyg.files.atomic_write`)."""
    with atomic_write(path) as f:
        f.write(payload)


def read_shard(
    path: Path, entry: dict[str, Any], mapped: bool = False, verify: bool = True
) -> DecodedShard:
    """The graphs of the shard file ``path`` of manifest ``entry``.

    Args:
        path: The shard file.
        entry: Its manifest entry (``bytes``, ``sha1``, ``count``).
        mapped: Map the file to find the tensors, then read them on access
            (:func:`~fokd_pyg.data.shard_file.file_backed`); the checksum is not read.
        verify: Check the SHA-1 (a shard just written from the bytes it was taken of
            need not be).

    Raises:
        ValueError: a size, checksum or graph count other than the entry's, or a file
            that is no shard (and whatever reading a damaged file raises).
    """
    size = path.stat().st_size
    if size != entry["bytes"]:
        raise ValueError(f"{size} bytes, manifest says {entry['bytes']}")
    if mapped:
        content = file_backed(torch.load(path, mmap=True, weights_only=True), path)
    elif verify:
        payload = path.read_bytes()
        if hashlib.sha1(payload).hexdigest() != entry["sha1"]:
            raise ValueError("checksum mismatch")
        content = torch.load(io.BytesIO(payload), weights_only=True)
    else:
        content = torch.load(path, weights_only=True)
    graphs = decode_shard(content, str(path))
    if len(graphs) != entry["count"]:
        raise ValueError(f"{len(graphs)} graphs, manifest says {entry['count']}")
    return graphs


@contextmanager
def cache_lock(cache_dir: Path, wait: bool = True) -> Iterator[None]:
    """An exclusive lock on ``cache_dir`` (a sibling lock file), or none on a read-only
    file system when the cache is complete (it is then read as it is; only a rebuild
    would write, and that fails naming the file). ``wait=False``: raise
    :class:`~fokd_pyg.files.LockHeld` when another process holds it."""
    with ExitStack() as stack:
        try:
            cache_dir.parent.mkdir(parents=True, exist_ok=True)
            lock = cache_dir.parent / f".{cache_dir.name}.lock"
            stack.enter_context(exclusive_lock(lock, wait=wait))
        except OSError as exc:
            unwritable = exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM)
            if not (unwritable and (cache_dir / MANIFEST).is_file()):
                raise OutputError(
                    exc.errno, f"cannot lock the graph cache {cache_dir}: {exc.strerror or exc}"
                ) from exc
        yield
