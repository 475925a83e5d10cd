"""Teacher cache: the frozen teacher's taps and outputs, computed once per training set.

A distillation epoch otherwise runs the teacher on every batch. The teacher is frozen
and in eval mode (no dropout), so its per-agent taps and outputs are a fixed function of
the graph: :func:`build_teacher_cache` runs it once over a dataset and stores, per graph,
``[N, ...]`` rows of every requested tap (with its mask) and of ``loc``, ``scale``,
``pi``, in a compact dtype (float16 by default), in one file written atomically and
keyed by the SHA-1 of the teacher checkpoint file and the dataset's cache key.

The file carries a SHA-256 of its tensors (:func:`tensors_digest`: names, dtypes,
shapes and bytes). A cache whose tensors do not match it, or hold a NaN or infinite
value, is rebuilt with a warning naming the file; a teacher that outputs non-finite
values is an error naming the scenes.

:class:`TeacherAnnotated` wraps the dataset and attaches the cached rows to each
graph's ``agent`` store (``teacher/<name>``); PyG's collation then concatenates them in
the batch's agent order, and :func:`teacher_outputs_from_batch` turns a batch back into
the ``{"taps": ..., "out": ...}`` the :class:`~fokd_pyg.distill.Distiller` accepts.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData
from torch_geometric.loader import DataLoader
from tqdm.auto import tqdm

from fokd_pyg.distill.distiller import TeacherOutputs
from fokd_pyg.files import atomic_write
from fokd_pyg.nn.taps import TapRecord, TapRecorder

__all__ = [
    "TeacherAnnotated",
    "TeacherCache",
    "build_teacher_cache",
    "teacher_outputs_from_batch",
    "tensors_digest",
]

#: Format of the cache file (part of the key ``fokd distill`` gives it).
CACHE_VERSION = 2
_OUTPUTS = ("loc", "scale", "pi")
_PREFIX = "teacher_"


def tensors_digest(fields: dict[str, Tensor], ptr: Tensor) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of ``fields`` (sorted) and ``ptr``."""
    digest = hashlib.sha256()
    for name, value in [*sorted(fields.items()), ("ptr", ptr)]:
        value = value.detach().cpu().contiguous()
        digest.update(f"{name}\0{value.dtype}\0{list(value.shape)}\0".encode())
        digest.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _non_finite(fields: dict[str, Tensor]) -> str | None:
    """The first float field holding a NaN or an infinity, else None."""
    for name, value in sorted(fields.items()):
        if value.is_floating_point() and not torch.isfinite(value).all():
            return name
    return None


class TeacherCache:
    """Per-graph teacher rows: ``fields[name]`` is ``[sum N, ...]``, graph ``i`` owns
    rows ``ptr[i]:ptr[i+1]``."""

    def __init__(self, fields: dict[str, Tensor], ptr: Tensor, key: dict[str, Any]) -> None:
        self.fields, self.ptr, self.key = fields, ptr, key

    def __len__(self) -> int:
        return int(self.ptr.numel() - 1)

    def rows(self, index: int) -> dict[str, Tensor]:
        a, b = int(self.ptr[index]), int(self.ptr[index + 1])
        return {name: value[a:b] for name, value in self.fields.items()}

    def save(self, path: Path) -> None:
        """Write the cache and its :func:`tensors_digest` to ``path`` (atomically)."""
        payload = {
            "fields": self.fields,
            "ptr": self.ptr,
            "key": json.dumps(self.key),
            "sha256": tensors_digest(self.fields, self.ptr),
        }
        with atomic_write(path) as f:
            torch.save(payload, f)

    @classmethod
    def load(cls, path: Path, key: dict[str, Any]) -> TeacherCache | None:
        """The cache at ``path`` if it is readable, was built for ``key``, matches its
        checksum and is finite; else None (with a warning naming the file and the reason
        when the file exists)."""
        if not path.is_file():
            return None
        try:
            raw = torch.load(path, map_location="cpu", weights_only=True)
            stored = json.loads(raw["key"])
            fields, ptr, checksum = raw["fields"], raw["ptr"], raw["sha256"]
        except Exception as exc:  # corrupt or truncated file
            warnings.warn(f"teacher cache {path} is unreadable ({exc}); rebuilding", stacklevel=2)
            return None
        if stored != key:
            warnings.warn(f"teacher cache {path} is stale (other key); rebuilding", stacklevel=2)
            return None
        if tensors_digest(fields, ptr) != checksum:
            warnings.warn(
                f"teacher cache {path} fails its checksum (tensors changed); rebuilding",
                stacklevel=2,
            )
            return None
        bad = _non_finite(fields)
        if bad is not None:
            warnings.warn(
                f"teacher cache {path}: field {bad!r} holds NaN or infinite values; rebuilding",
                stacklevel=2,
            )
            return None
        return cls(fields, ptr, stored)


def _records(
    teacher: nn.Module, batch: Any, taps: Sequence[str]
) -> tuple[dict[str, TapRecord], dict[str, Tensor]]:
    with torch.no_grad(), TapRecorder(teacher, list(taps), detach=True) as records:
        out = teacher(batch)
    return dict(records), out


def build_teacher_cache(
    teacher: nn.Module,
    dataset: Any,
    taps: Sequence[str],
    path: str | os.PathLike[str],
    key: dict[str, Any],
    dtype: torch.dtype = torch.float16,
    batch_size: int = 32,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> TeacherCache:
    """Load the cache at ``path`` for ``key``, or run ``teacher`` over ``dataset`` and
    write it (atomically).

    Args:
        teacher: The frozen teacher (put in eval mode here).
        dataset: Graphs, in the order training will index them.
        taps: Tap names to store (per-agent ``[N, ...]`` rows).
        path: Cache file.
        key: What the cache depends on (teacher digest, dataset key, taps, dtype).
        dtype: Storage dtype of float tensors (masks stay bool).
    """
    path = Path(path)
    cached = TeacherCache.load(path, key)
    if cached is not None:
        if len(cached) != len(dataset):
            raise ValueError(
                f"teacher cache {path} has {len(cached)} graphs, dataset {len(dataset)}"
            )
        return cached
    teacher.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    chunks: dict[str, list[Tensor]] = {}
    counts: list[Tensor] = []
    bar = tqdm(loader, desc="teacher cache", disable=not progress, unit="batch", leave=False)
    for batch in bar:
        batch = batch.to(device)
        records, out = _records(teacher, batch, taps)
        n = batch["agent"].num_nodes
        counts.append(batch["agent"].ptr.diff().cpu())
        for name in taps:
            if name not in records:
                raise KeyError(f"tap {name!r} of the teacher did not fire")
            rec = records[name]
            if rec.value.shape[0] != n:
                raise ValueError(
                    f"tap {name!r} has {rec.value.shape[0]} rows for {n} agents: only per-agent "
                    "taps can be cached"
                )
            mask = rec.mask if rec.mask is not None else torch.ones(n, dtype=torch.bool)
            chunks.setdefault(f"tap/{name}", []).append(rec.value.to("cpu", dtype))
            chunks.setdefault(f"mask/{name}", []).append(mask.to("cpu"))
        for name in _OUTPUTS:
            chunks.setdefault(f"out/{name}", []).append(out[name].detach().to("cpu", dtype))
        _check_finite(chunks, batch, path)
    sizes = torch.cat(counts) if counts else torch.zeros(0, dtype=torch.long)
    ptr = torch.cat([torch.zeros(1, dtype=torch.long), sizes.long().cumsum(0)])
    fields = {name: torch.cat(parts) for name, parts in chunks.items()}
    cache = TeacherCache(fields, ptr, key)
    cache.save(path)
    return cache


def _check_finite(chunks: dict[str, list[Tensor]], batch: Any, path: Path) -> None:
    """Refuse a teacher whose latest batch of taps or outputs is not finite."""
    bad = _non_finite({name: parts[-1] for name, parts in chunks.items()})
    if bad is not None:
        ids = ", ".join(map(str, getattr(batch, "scene_id", None) or []))
        raise ValueError(
            f"teacher cache {path}: the teacher's {bad!r} is NaN or infinite on scenes {ids} "
            "(in the cache's dtype); check the teacher checkpoint"
        )


class TeacherAnnotated(torch.utils.data.Dataset):
    """``dataset[i]`` with the cached teacher rows attached as ``agent['teacher_<field>']``."""

    def __init__(self, dataset: Any, cache: TeacherCache) -> None:
        if len(cache) != len(dataset):
            raise ValueError(f"teacher cache has {len(cache)} graphs, dataset {len(dataset)}")
        self.dataset, self.cache = dataset, cache

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        graph = self.dataset[index]
        agent = graph["agent"]
        rows = self.cache.rows(index)
        if next(iter(rows.values())).shape[0] != agent.num_nodes:
            raise ValueError(
                f"teacher cache rows of graph {index} ({graph.scene_id}) do not match its agents"
            )
        for name, value in rows.items():
            agent[_PREFIX + name.replace("/", "_")] = value
        return graph


def teacher_outputs_from_batch(batch: HeteroData, taps: Sequence[str]) -> TeacherOutputs:
    """The Distiller's ``teacher_outputs`` from a batch of :class:`TeacherAnnotated` graphs
    (float32 again)."""
    agent = batch["agent"]
    records = {
        name: TapRecord(agent[f"{_PREFIX}tap_{name}"].float(), agent[f"{_PREFIX}mask_{name}"])
        for name in taps
    }
    out = {name: agent[f"{_PREFIX}out_{name}"].float() for name in _OUTPUTS}
    return {"taps": records, "out": out}
