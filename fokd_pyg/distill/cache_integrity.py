"""Integrity checks of a teacher cache's tensors: a checksum and a NaN / infinity scan,
both read in chunks so that a memory-mapped cache is never copied whole."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator

import torch
from torch import Tensor

__all__ = ["CHUNK", "flat_chunks", "non_finite_field", "tensors_digest"]

#: Elements checked or hashed at a time (bounded memory on a memory-mapped cache).
CHUNK = 1 << 24


def flat_chunks(value: Tensor, size: int | None = None) -> Iterator[Tensor]:
    """``value`` flattened, in consecutive pieces of at most ``size`` (default
    :data:`CHUNK`) elements."""
    size = CHUNK if size is None else size
    flat = value.detach().cpu().contiguous().reshape(-1)
    for start in range(0, flat.numel(), size):
        yield flat[start : start + size]


def tensors_digest(fields: dict[str, Tensor], ptr: Tensor) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of ``fields`` (sorted) and ``ptr``
    (read in chunks: a memory-mapped field is never copied whole)."""
    digest = hashlib.sha256()
    for name, value in [*sorted(fields.items()), ("ptr", ptr)]:
        digest.update(f"{name}\0{value.dtype}\0{list(value.shape)}\0".encode())
        for chunk in flat_chunks(value):
            digest.update(chunk.view(torch.uint8).numpy().data)
    return digest.hexdigest()


def non_finite_field(fields: dict[str, Tensor]) -> str | None:
    """The first float field holding a NaN or an infinity, else None."""
    for name, value in sorted(fields.items()):
        if value.is_floating_point() and not all(
            bool(torch.isfinite(c).all()) for c in flat_chunks(value)
        ):
            return name
    return None
