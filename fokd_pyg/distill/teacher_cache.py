"""Teacher cache: the frozen teacher's taps and outputs, computed once per training set.

A distillation epoch otherwise runs the teacher on every batch. The teacher is frozen
and in eval mode (no dropout), so its per-agent taps and outputs are a fixed function of
the graph: :func:`build_teacher_cache` runs it once over a dataset and stores, per graph,
``[N, ...]`` rows of every requested tap (with its mask) and of ``loc``, ``scale``,
``pi``, in a compact dtype (float16 by default), in one file written atomically and
keyed by the SHA-1 of the teacher checkpoint file and the dataset's cache key.

**Goal-based teachers** (``output_distribution = "goal_heatmap"``) also
get, per agent, ``goal_frame [N, 3]`` and ``target_mask [N]``, and per goal the
``goal_top_n`` (100, the paper's ``N``; all when fewer) most probable goals of every
agent, chosen by :func:`~fokd_pyg.distill.goal_heatmap.top_goals` in the order it
returns them: ``goal/pos [G, 2]`` (goal frame), ``goal/log_prob [G]`` (the teacher's,
not renormalised), ``goal/agent [G]`` (the agent's row within its scene) and
``goal/scene [G]`` (the dataset index of its scene, non-decreasing). These are stored
in float32 / int32 whatever ``dtype``: goal KD from the cache is then exactly goal KD
from the live teacher (it keeps the same goals, in the same order, with the same
values). A teacher with a ``goal_search`` switch is run with it off while
the cache is built: goal KD never reads the goal sets its evaluation searches for, and
the search dominates its eval forward; its cached ``loc`` / ``pi`` are then those of its
``K`` most probable goals. The goal helpers: :mod:`~fokd_pyg.distill.teacher_cache_goals`.

The file carries a SHA-256 of its tensors (:func:`tensors_digest`: names, dtypes,
shapes and bytes). A cache whose tensors do not match it, or hold a NaN or infinite
value, or goals out of order, is rebuilt with a warning naming the file; a teacher that
outputs non-finite values is an error naming the scenes.

**Streaming.** With ``mmap`` the file is memory-mapped (``torch.load(mmap=True)``)
instead of read: the OS pages rows in as graphs are indexed, so a cache larger than
memory can be trained from. :func:`build_teacher_cache` follows the graph cache's
setting (``TrainConfig.cache_mmap``, which its dataset carries) unless told; ``auto``
maps a file larger than :func:`~fokd_pyg.data.graph_cache_files.mmap_threshold`. The
checksum and the finiteness check read the tensors in chunks of 16 MiB, in both modes, so
that validation never holds a second copy of a field. Building still gathers the whole cache
in memory before writing it (then re-opens it mapped).

Reading the cache back into batches: :mod:`fokd_pyg.distill.teacher_annotated`.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch_geometric.loader import DataLoader
from tqdm.auto import tqdm

from fokd_pyg.data.graph_cache_files import mmap_threshold
from fokd_pyg.distill.cache_integrity import non_finite_field, tensors_digest
from fokd_pyg.distill.goal_heatmap import PAPER_TOP_N
from fokd_pyg.distill.teacher_annotated import (
    GOAL_STORE,
    OUTPUTS,
    TeacherAnnotated,
    teacher_outputs_from_batch,
)
from fokd_pyg.distill.teacher_cache_goals import (
    GOAL_OUTPUTS,
    goal_chunk,
    goal_problem,
    is_goal_teacher,
    with_goals,
)
from fokd_pyg.files import atomic_write
from fokd_pyg.nn.taps import TapRecord, TapRecorder

__all__ = [
    "GOAL_STORE",
    "TeacherAnnotated",
    "TeacherCache",
    "build_teacher_cache",
    "graph_cache_mmap",
    "teacher_outputs_from_batch",
    "tensors_digest",
]

#: Format of the cache file (part of the key ``fokd distill`` gives it).
CACHE_VERSION = 3


class TeacherCache:
    """Per-graph teacher rows: ``fields[name]`` is ``[sum N, ...]``, graph ``i`` owns
    rows ``ptr[i]:ptr[i+1]``; ``goals[name]`` (goal-based teachers, else None) is
    ``[G, ...]``, graph ``i`` owns the goals whose ``goals["scene"]`` is ``i``
    (``goal_ptr [len + 1]``).

    Args:
        fields: Per-agent rows (``tap/<name>``, ``mask/<name>``, ``out/<name>``).
        ptr: ``[len + 1]`` row offsets of the graphs.
        key: What the cache was built for.
        goals: ``pos [G, 2]``, ``log_prob [G]``, ``agent [G]`` (row within its scene),
            ``scene [G]`` (non-decreasing), or None.
        goal_top_n: Goals kept per agent when the cache was built (None without goals).
        mapped: Whether the tensors are memory-mapped from the file.
    """

    def __init__(
        self,
        fields: dict[str, Tensor],
        ptr: Tensor,
        key: dict[str, Any],
        goals: dict[str, Tensor] | None = None,
        goal_top_n: int | None = None,
        mapped: bool = False,
    ) -> None:
        self.fields, self.ptr, self.key = fields, ptr, key
        self.goals, self.goal_top_n, self.mapped = goals, goal_top_n, mapped
        self.goal_ptr: Tensor | None = None
        if goals is not None:
            bounds = torch.arange(len(self) + 1, dtype=goals["scene"].dtype)
            self.goal_ptr = torch.searchsorted(goals["scene"], bounds)

    def __len__(self) -> int:
        return int(self.ptr.numel() - 1)

    def rows(self, index: int) -> dict[str, Tensor]:
        """Graph ``index``'s per-agent rows ``{name: [N_i, ...]}`` (views)."""
        a, b = int(self.ptr[index]), int(self.ptr[index + 1])
        return {name: value[a:b] for name, value in self.fields.items()}

    def goal_rows(self, index: int) -> dict[str, Tensor] | None:
        """Graph ``index``'s goals ``{name: [G_i, ...]}`` (views), or None without goals."""
        if self.goals is None or self.goal_ptr is None:
            return None
        a, b = int(self.goal_ptr[index]), int(self.goal_ptr[index + 1])
        return {name: value[a:b] for name, value in self.goals.items()}

    def save(self, path: Path) -> None:
        """Write the cache and its :func:`tensors_digest` to ``path`` (atomically)."""
        payload: dict[str, Any] = {
            "fields": self.fields,
            "ptr": self.ptr,
            "key": json.dumps(self.key),
            "sha256": tensors_digest(with_goals(self.fields, self.goals), self.ptr),
        }
        if self.goals is not None:
            payload.update(goals=self.goals, goal_top_n=self.goal_top_n)
        with atomic_write(path) as f:
            torch.save(payload, f)

    @classmethod
    def load(cls, path: Path, key: dict[str, Any], mmap: bool | None = None) -> TeacherCache | None:
        """The cache at ``path`` if it is readable, was built for ``key``, matches its
        checksum, is finite and has well-formed goals; else None (with a warning naming the
        file and the reason when the file exists).

        Args:
            path: Cache file.
            key: What it must have been built for.
            mmap: Memory-map the tensors (True), read them (False), or map a file larger
                than :func:`~fokd_pyg.data.graph_cache_files.mmap_threshold` (None).
        """
        if not path.is_file():
            return None
        mapped = _use_mmap(mmap, path)
        try:
            raw = torch.load(path, map_location="cpu", weights_only=True, mmap=mapped)
            stored = json.loads(raw["key"])
            fields, ptr, checksum = raw["fields"], raw["ptr"], raw["sha256"]
            goals, top_n = raw.get("goals"), raw.get("goal_top_n")
        except Exception as exc:  # corrupt or truncated file
            warnings.warn(f"teacher cache {path} is unreadable ({exc}); rebuilding", stacklevel=2)
            return None
        if stored != key:
            warnings.warn(f"teacher cache {path} is stale (other key); rebuilding", stacklevel=2)
            return None
        if tensors_digest(with_goals(fields, goals), ptr) != checksum:
            warnings.warn(
                f"teacher cache {path} fails its checksum (tensors changed); rebuilding",
                stacklevel=2,
            )
            return None
        bad = non_finite_field(with_goals(fields, goals))
        if bad is not None:
            warnings.warn(
                f"teacher cache {path}: field {bad!r} holds NaN or infinite values; rebuilding",
                stacklevel=2,
            )
            return None
        problem = None if goals is None else goal_problem(goals, int(ptr.numel() - 1))
        if problem is not None:
            warnings.warn(f"teacher cache {path}: {problem}; rebuilding", stacklevel=2)
            return None
        return cls(fields, ptr, stored, goals, top_n, mapped)


def _use_mmap(mmap: bool | None, path: Path) -> bool:
    """``mmap``, or (None) whether the file is larger than the mapping threshold."""
    if mmap is not None:
        return mmap
    return path.stat().st_size > mmap_threshold()


def graph_cache_mmap(dataset: Any) -> bool | None:
    """The ``mmap`` setting of the graph cache under ``dataset`` (through ``Subset`` and
    other wrappers with a ``dataset`` attribute): ``TrainConfig.cache_mmap`` as
    :func:`~fokd_pyg.training.load_dataset` passed it; None (auto) when there is none."""
    seen = 0
    while dataset is not None and seen < 16:
        if hasattr(dataset, "mmap"):
            value = dataset.mmap
            return value if value is None else bool(value)
        dataset, seen = getattr(dataset, "dataset", None), seen + 1
    return None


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
    mmap: bool | None = None,
    goal_top_n: int = PAPER_TOP_N,
) -> TeacherCache:
    """Load the cache at ``path`` for ``key``, or run ``teacher`` over ``dataset`` and
    write it (atomically).

    Args:
        teacher: The frozen teacher (put in eval mode here).
        dataset: Graphs, in the order training will index them.
        taps: Tap names to store (per-agent ``[N, ...]`` rows).
        path: Cache file.
        key: What the cache depends on (teacher digest, dataset key, taps, dtype).
        dtype: Storage dtype of float tensors (masks and goals excepted).
        mmap: Memory-map the cache (True), read it into memory (False); None: as the
            graph cache of ``dataset`` is (:func:`graph_cache_mmap`), by size when that
            is automatic.
        goal_top_n: Goals stored per agent of a goal-based teacher (the goal KD's
            ``top_n``; a cache built with another is rebuilt).
    """
    path = Path(path)
    if goal_top_n < 1:
        raise ValueError(f"goal_top_n must be >= 1, got {goal_top_n}")
    if mmap is None:
        mmap = graph_cache_mmap(dataset)
    goal_teacher = is_goal_teacher(teacher)
    cached = TeacherCache.load(path, key, mmap)
    if cached is not None and goal_teacher and cached.goal_top_n != goal_top_n:
        warnings.warn(
            f"teacher cache {path} holds {cached.goal_top_n} goals per agent, not "
            f"{goal_top_n}; rebuilding",
            stacklevel=2,
        )
        cached = None
    if cached is not None:
        if len(cached) != len(dataset):
            raise ValueError(
                f"teacher cache {path} has {len(cached)} graphs, dataset {len(dataset)}"
            )
        return cached
    teacher.eval()
    search = goal_teacher and bool(getattr(teacher, "goal_search", False))
    if search:  # goal KD reads the heat map, never the goal sets searched for
        setattr(teacher, "goal_search", False)  # noqa: B010 - a plain attribute of nn.Module
    top_n = goal_top_n if goal_teacher else None
    try:
        args = (teacher, dataset, taps, path, key, dtype, batch_size, device, progress, mmap)
        return _build(*args, top_n)
    finally:
        if search:
            setattr(teacher, "goal_search", True)  # noqa: B010


def _build(
    teacher: nn.Module,
    dataset: Any,
    taps: Sequence[str],
    path: Path,
    key: dict[str, Any],
    dtype: torch.dtype,
    batch_size: int,
    device: str | torch.device,
    progress: bool,
    mmap: bool | None,
    goal_top_n: int | None,
) -> TeacherCache:
    """Run ``teacher`` over ``dataset`` and write the cache (:func:`build_teacher_cache`;
    ``goal_top_n`` None: not a goal-based teacher)."""
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    chunks: dict[str, list[Tensor]] = {}
    goal_chunks: dict[str, list[Tensor]] = {}
    counts: list[Tensor] = []
    first = 0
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
        for name in OUTPUTS:
            chunks.setdefault(f"out/{name}", []).append(out[name].detach().to("cpu", dtype))
        if goal_top_n is not None:
            for name, value in goal_chunk(out, batch, first, goal_top_n).items():
                goal_chunks.setdefault(name, []).append(value)
            for name in GOAL_OUTPUTS:
                wanted = torch.bool if name == "target_mask" else torch.float32
                chunks.setdefault(f"out/{name}", []).append(out[name].detach().to("cpu", wanted))
            _check_finite({f"goal/{k}": v for k, v in goal_chunks.items()}, batch, path)
        _check_finite(chunks, batch, path)
        first += int(batch.num_graphs)
    sizes = torch.cat(counts) if counts else torch.zeros(0, dtype=torch.long)
    ptr = torch.cat([torch.zeros(1, dtype=torch.long), sizes.long().cumsum(0)])
    fields = {name: torch.cat(parts) for name, parts in chunks.items()}
    goals = None
    if goal_top_n is not None:
        goals = {name: torch.cat(parts) for name, parts in goal_chunks.items()}
        if not goals:  # an empty dataset
            goals = {"pos": torch.zeros(0, 2), "log_prob": torch.zeros(0)}
            goals.update(agent=torch.zeros(0, dtype=torch.int32), scene=goals["agent"].clone())
    cache = TeacherCache(fields, ptr, key, goals, goal_top_n)
    cache.save(path)
    if _use_mmap(mmap, path):  # train from the mapped file, not the copy built here
        del cache, fields, goals, chunks, goal_chunks
        mapped = TeacherCache.load(path, key, mmap=True)
        if mapped is None:
            raise RuntimeError(f"teacher cache {path} just written cannot be read back")
        return mapped
    return cache


def _check_finite(chunks: dict[str, list[Tensor]], batch: Any, path: Path) -> None:
    """Refuse a teacher whose latest batch of taps or outputs is not finite."""
    bad = non_finite_field({name: parts[-1] for name, parts in chunks.items()})
    if bad is not None:
        ids = ", ".join(map(str, getattr(batch, "scene_id", None) or []))
        raise ValueError(
            f"teacher cache {path}: the teacher's {bad!r} is NaN or infinite on scenes {ids} "
            "(in the cache's dtype); check the teacher checkpoint"
        )
