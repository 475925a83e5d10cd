"""A cache shard's tensors read from its file with ``pread``, instead of kept mapped.

``torch.load(path, mmap=True)`` maps a shard file, and every page of a mapping that a
reader touches stays in the process's resident memory until the mapping goes: one epoch
over a memory-mapped cache would leave all of it resident. :func:`file_backed` keeps the
mapping only while a shard is opened: each packed field's tensor becomes a
:class:`FileTensor`, its shape, dtype and byte offset in the file, whose
:meth:`FileTensor.narrow` reads one graph's slice with ``os.pread`` into fresh memory. The
data pass through the page cache (the kernel's, not counted in the process's RSS) and
only the graphs in use are resident.

Offsets: ``torch.save`` writes an uncompressed zip whose ``<archive>/data/<key>`` records
hold the storages, and ``torch.load(mmap=True)`` maps the whole file once, so a mapped
tensor's address minus the mapping's start is its offset in the file. The start is found
from the lowest storage address and the first data record, and every storage is checked
to begin at a record. Everything else that is a tensor (offsets, flags, stored ints and
strings, empty fields, per-graph ragged tensors) is copied into memory, since any view of
the mapping keeps it.
"""

from __future__ import annotations

import os
import sys
import zipfile
from collections import OrderedDict
from math import prod
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

__all__ = ["MAX_OPEN_FILES", "FileTensor", "ShardFile", "file_backed"]


#: Shard files a process keeps open at most (the least recently read are closed).
MAX_OPEN_FILES = 64

_OPEN: OrderedDict[int, Any] = OrderedDict()  # id(ShardFile) -> its open file


class ShardFile:
    """A shard file for ``pread``, opened on demand (at most :data:`MAX_OPEN_FILES` per
    process); every (re)open checks that it is still the file first opened (device, inode,
    size and modification time), so a replaced file raises instead of being misread. It
    pickles as its path and that identity."""

    def __init__(self, path: Path) -> None:
        self.path = path
        st = os.stat(path)
        self.identity = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)

    def _handle(self) -> Any:
        key = id(self)
        handle = _OPEN.get(key)
        if handle is not None:
            _OPEN.move_to_end(key)
            return handle
        handle = open(self.path, "rb", buffering=0)  # noqa: SIM115 - kept open
        st = os.fstat(handle.fileno())
        if (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns) != self.identity:
            handle.close()
            raise OSError(f"cache shard {self.path} was replaced since it was opened")
        _OPEN[key] = handle
        while len(_OPEN) > MAX_OPEN_FILES:
            _OPEN.popitem(last=False)[1].close()
        return handle

    def pread(self, size: int, offset: int) -> bytearray:
        """``size`` bytes at ``offset``."""
        buffer = bytearray(size)
        got = os.preadv(self._handle().fileno(), [buffer], offset)
        if got != size:
            raise OSError(f"cache shard {self.path}: read {got} of {size} bytes at {offset}")
        return buffer

    def __del__(self) -> None:
        handle = _OPEN.pop(id(self), None)
        if handle is not None:
            handle.close()


class FileTensor:
    """A C-contiguous tensor stored at ``offset`` in a shard file.

    Attributes:
        shape: its shape.
        dtype: its dtype.
    """

    def __init__(self, file: ShardFile, offset: int, shape: tuple[int, ...], dtype: Any) -> None:
        self.file, self.offset, self.shape, self.dtype = file, offset, torch.Size(shape), dtype
        self.itemsize = torch.empty(0, dtype=dtype).element_size()

    def narrow(self, dim: int, start: int, length: int) -> Tensor:
        """``tensor.narrow(dim, start, length)`` as a fresh tensor read from the file: one
        ``pread`` per index of the dimensions before ``dim``."""
        lead, inner = prod(self.shape[:dim]), prod(self.shape[dim + 1 :])
        out_shape = (*self.shape[:dim], length, *self.shape[dim + 1 :])
        block = length * inner * self.itemsize
        if block == 0 or lead == 0:
            return torch.empty(out_shape, dtype=self.dtype)
        parts = []
        for k in range(lead):
            at = self.offset + (k * self.shape[dim] + start) * inner * self.itemsize
            parts.append(self.file.pread(block, at))
        buffer = parts[0] if lead == 1 else bytearray().join(parts)
        return torch.frombuffer(buffer, dtype=self.dtype).view(out_shape)


def _record_offsets(path: Path) -> list[int]:
    """File offsets of the storage records (``<archive>/data/<key>``) of a torch zip."""
    offsets = []
    with zipfile.ZipFile(path) as archive, open(path, "rb") as raw:
        names = archive.namelist()
        order = [n for n in names if n.endswith("/byteorder")]
        if order and archive.read(order[0]).decode() != sys.byteorder:
            raise ValueError(f"{path}: stored in the other byte order")
        for info in archive.infolist():
            parts = info.filename.split("/")
            if len(parts) == 3 and parts[1] == "data" and parts[2].isdigit():
                if info.compress_type != zipfile.ZIP_STORED:
                    raise ValueError(f"{path}: compressed storage record {info.filename}")
                raw.seek(info.header_offset)
                header = raw.read(30)
                name_len = int.from_bytes(header[26:28], "little")
                extra_len = int.from_bytes(header[28:30], "little")
                offsets.append(info.header_offset + 30 + name_len + extra_len)
    return sorted(offsets)


def _tensors(entry: dict[str, Any]) -> list[Tensor]:
    """The tensors of a stored field, those in lists (ragged fields) included."""
    found = []
    for value in entry.values():
        for item in value if isinstance(value, list) else [value]:
            if isinstance(item, Tensor):
                found.append(item)
    return found


def _copied(value: Any) -> Any:
    """``value`` with its tensors (also those in a list) copied off the mapping."""
    if isinstance(value, Tensor):
        return value.clone()
    if isinstance(value, list):
        return [v.clone() if isinstance(v, Tensor) else v for v in value]
    return value


def _mapping_start(starts: set[int], offsets: list[int]) -> int | None:
    """The address at which the file is mapped: the lowest storage address minus the
    offset of the record it begins, tried from the first record on (records of empty
    storages have no address to match); None when no choice puts every storage at a
    record."""
    records = set(offsets)
    lowest = min(starts)
    for offset in offsets:
        base = lowest - offset
        if {s - base for s in starts} <= records:
            return base
    return None


def file_backed(content: dict[str, Any], path: Path) -> dict[str, Any]:
    """A shard dict loaded with ``torch.load(path, mmap=True)`` with the ``data`` tensor
    of every packed field replaced by a :class:`FileTensor` (see the module docstring);
    the caller drops ``content`` so that the mapping goes.

    Raises:
        ValueError: when the file's layout is not the one described above.
    """
    fields = content["fields"]
    packed = {i for i, e in enumerate(fields) if "data" in e and e["data"].numel() > 0}
    mapped = [t for e in fields for t in _tensors(e) if t.numel() > 0]
    out = []
    for i, entry in enumerate(fields):  # what stays a tensor is copied: any view holds the map
        kept = {"data"} if i in packed else set()
        out.append({k: v if k in kept else _copied(v) for k, v in entry.items()})
    if not packed:
        return {**content, "fields": out}
    offsets = _record_offsets(path)
    if not offsets:
        raise ValueError(f"{path}: no storage records")
    starts = {int(t.untyped_storage().data_ptr()) for t in mapped}
    base = _mapping_start(starts, offsets)
    if base is None:
        raise ValueError(f"{path}: storages do not start at its records")
    shard = ShardFile(path)
    for i in sorted(packed):
        data: Tensor = out[i]["data"]
        if not data.is_contiguous():
            raise ValueError(f"{path}: non-contiguous field {out[i]['attr']!r}")
        at = int(data.data_ptr()) - base
        out[i]["data"] = FileTensor(shard, at, tuple(data.shape), data.dtype)
    return {**content, "fields": out}
