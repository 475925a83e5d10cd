"""A PyG dataset over any :class:`SceneSource`, with an on-disk cache of built graphs.

:class:`SceneGraphDataset` subclasses :class:`torch_geometric.data.Dataset` (so
``torch_geometric.loader.DataLoader``, ``index_select``, ``shuffle`` and ``transform``
work as usual) and returns :class:`~fokd_pyg.graph.SceneGraph` s.

Cache layout (its files and lock: :mod:`fokd_pyg.data.graph_cache_files`):
``root/<source name>-<hash>/`` where ``hash`` is the first 12 hex digits of the SHA-1 of
``json({source: source.cache_key(), graph: build_graph arguments, schema:
SCHEMA_VERSION})`` (keys sorted); the ``build_graph`` arguments include its defaults, so
changing a parameter, a default or the schema gives a new folder and a stale cache is
never read. The folder holds

* ``shard-NNNNN.pt``: ``shard_size`` consecutive graphs (256 by default, so Argoverse 1
  mini train is 14 files). A shard is a plain dict written by ``torch.save`` and read by
  ``torch.load(weights_only=True)``: for every (store, attribute) the graphs' tensors are
  concatenated along their PyG ``__cat_dim__`` with offsets ``ptr [n + 1]`` (a few hundred
  tensors per shard instead of tens of thousands, which is what makes loading fast);
  int64 tensors whose values fit are stored (on disk and in memory) as int32 and widened
  per graph on access; tensors that cannot be concatenated are kept one per graph;
  strings and ints stay lists;
* ``manifest.json``: the hashed key, the graph count and every shard's range, byte size
  and SHA-1.

Both are written to a temporary file in the folder and moved into place with
``os.replace``. On open every shard is read, checked against the manifest and decoded; a
missing, truncated, corrupt or mismatching shard is rebuilt with a warning naming the
file (a bad or stale manifest rebuilds the whole cache). All graphs then stay in memory,
so shuffled access never touches the disk;
``mmap=True`` reads graphs from the files on access instead, for caches larger than
memory: each shard is mapped only while it is opened, to find its tensors, and a graph's
slices are then read with ``pread`` (:mod:`fokd_pyg.data.shard_file`), so that the pages
an epoch has touched stay in the kernel's page cache instead of this process's resident
memory. By default a cache larger than a quarter of RAM
(:func:`~fokd_pyg.data.graph_cache_files.mmap_threshold`) is read this way.
``ds[i]`` slices a graph out as fresh tensors: a model that mutates its input cannot
corrupt the cache.

Building (``workers > 0``) runs a ``concurrent.futures`` process pool (a worker that
dies raises instead of hanging), each worker building whole shards with its share of the
CPUs as torch threads (CPUs // workers, at least 1), while the parent loads each finished
shard. Workers start from a ``forkserver`` (``spawn`` where there is none) that has
imported this module, the source's and that of a source it wraps (``source.source``):
the server pays the torch import once per Python process, later pools start in
milliseconds. The source must be picklable (it may drop big arrays in ``__getstate__``
and reload them); the parent's ``sys.path`` goes with it. Like every ``forkserver`` /
``spawn`` child, each worker first re-runs the main script as module ``__mp_main__``, so
a script must keep its top-level code under ``if __name__ == "__main__":``; a dataset
opened by that re-run while the cache is locked (by the parent, which waits for its
workers) raises a ``RuntimeError`` saying so instead of waiting forever for the lock.

Not ``fork``: a forked child that enters an OpenMP region after the parent ran a
multi-threaded torch op (here: ``min`` of a large shard tensor) hangs in libgomp unless
it stays on one torch thread (DataLoader's fix), and a build worker may have more than
one.

If a scene fails, the error propagates (a source's
:class:`~fokd_pyg.scene.SceneError` names the scene and its file; other errors are
wrapped in a ``RuntimeError`` naming the source and scene index) and neither the shards
of that build, nor its temporary files, nor a manifest are left on disk. Opening holds an
``flock`` on ``root/.<folder>.lock``, so processes that open one cache at once (the
ranks of a ``torchrun`` job) build it once; the others wait, then read it. A complete
cache on a read-only file system is read without the lock. Build workers end themselves
when the process that started them is gone (killed), instead of building on.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import pickle
import sys
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from torch_geometric.data import Dataset
from tqdm import tqdm

from fokd_pyg.data.build_workers import (
    build_shard,
    preload_modules,
    reimported_main_script,
    scene_error,
    usable_cpus,
    worker_build,
    worker_init,
)
from fokd_pyg.data.graph_cache_files import (
    MANIFEST,
    atomic_write_bytes,
    cache_folder_name,
    cache_lock,
    mmap_threshold,
    read_shard,
)
from fokd_pyg.data.shard_codec import (
    SCHEMA_VERSION,
    SHARD_FORMAT,
    DecodedShard,
)
from fokd_pyg.data.source import SceneSource
from fokd_pyg.files import LockHeld
from fokd_pyg.graph import SceneGraph

__all__ = ["SCHEMA_VERSION", "SceneGraphDataset"]


class SceneGraphDataset(Dataset):
    """Graphs of every scene of ``source``, built once and cached under ``root``.

    Args:
        source: Any :class:`~fokd_pyg.data.source.SceneSource`.
        root: Folder of caches; this dataset uses ``root/<name>-<hash>/``.
        graph_kwargs: Keyword arguments of :func:`fokd_pyg.graph.build_graph`.
        workers: Worker processes for building (0: in this process).
        progress: Show a tqdm progress bar while building.
        transform: Applied to each graph on access (PyG convention).
        shard_size: Graphs per shard file when building.
        start_method: ``multiprocessing`` start method of the workers (default
            ``forkserver``, else ``spawn``; see the module docstring for why not ``fork``).
        mmap: Read graphs from the shard files on access instead of loading the shards:
            opening checks file sizes (not checksums) and maps each file briefly to find
            its tensors; ``ds[i]`` then reads graph ``i``'s slices with ``pread``, for
            caches beyond RAM. A shard file replaced since the dataset opened it (by
            another process's rebuild) raises an ``OSError`` naming it: open the dataset
            again. None (the default): when the cache is larger than
            :func:`~fokd_pyg.data.graph_cache_files.mmap_threshold`.

    ``ds[i]`` is the :class:`~fokd_pyg.graph.SceneGraph` of ``source[i]``.

    Attributes:
        build_report: None when every shard was read from the cache; else what this open
            built: ``scenes``, ``shards``, ``workers``, ``wall_s`` (from the first shard
            to the last one loaded), ``builder_cpu_s`` (CPU time of the processes that
            built the shards, all their threads, summed: the workers, or this process
            for ``workers=0``) and ``parent_cpu_s`` (this process, including loading the
            shards).
    """

    def __init__(
        self,
        source: SceneSource,
        root: str | os.PathLike[str],
        graph_kwargs: dict[str, Any] | None = None,
        workers: int = 0,
        progress: bool = True,
        transform: Callable[[Any], Any] | None = None,
        shard_size: int = 256,
        start_method: str | None = None,
        mmap: bool | None = None,
    ) -> None:
        methods = mp.get_all_start_methods()
        default = "forkserver" if "forkserver" in methods else "spawn"
        self.start_method = start_method or default
        if self.start_method not in methods:
            raise ValueError(f"start_method {start_method!r} not in {methods}")
        if workers < 0 or shard_size < 1:
            raise ValueError(f"need workers >= 0 and shard_size >= 1, got {workers}, {shard_size}")
        self.source, self.mmap = source, mmap
        self._cache_bytes = 0
        self.graph_kwargs = dict(graph_kwargs or {})
        try:
            folder_name, self.key = cache_folder_name(source, self.graph_kwargs)
        except TypeError as exc:
            raise ValueError(f"bad graph_kwargs {self.graph_kwargs}: {exc}") from exc
        self.cache_dir = Path(root).expanduser() / folder_name
        super().__init__(root=str(root), transform=transform, log=False)
        self._shards: list[DecodedShard] = []
        self.build_report: dict[str, Any] | None = None
        self._builder_cpu_s = 0.0
        self._where: list[tuple[int, int]] = []  # graph -> (shard, index in shard)
        # In a worker's re-run of an unguarded main script the cache may be locked by the
        # run that started the worker, which waits for it: refuse instead of waiting.
        script, locked = reimported_main_script(), False
        try:
            with cache_lock(self.cache_dir, wait=script is None):
                locked = True
                self._open(workers, progress, shard_size)
        except LockHeld as exc:
            if locked:
                raise
            raise RuntimeError(
                f"SceneGraphDataset was created while a worker process re-ran the main script "
                f"{script}, and its cache is locked by {exc.holder or 'another process'} "
                "(the run that started the worker, waiting for it): put the script's "
                'top-level code under `if __name__ == "__main__":`, or build with workers=0'
            ) from exc

    @property
    def mapped(self) -> bool:
        """Whether the shards are memory-mapped (``mmap``, or by size when it is None)."""
        if self.mmap is not None:
            return self.mmap
        return self._cache_bytes > mmap_threshold()

    @property
    def processed_dir(self) -> str:
        return str(self.cache_dir)

    def len(self) -> int:
        return len(self._where)

    def get(self, idx: int) -> SceneGraph:
        shard, i = self._where[idx]
        return self._shards[shard][i]

    # -- cache -------------------------------------------------------------------------

    def _open(self, workers: int, progress: bool, shard_size: int) -> None:
        manifest = self._read_manifest()
        if manifest is None:
            total = len(self.source)
            starts = range(0, total, shard_size)
            shards = [
                {"file": f"shard-{j:05d}.pt", "start": s, "count": min(shard_size, total - s)}
                for j, s in enumerate(starts)
            ]
            manifest = {"key": self.key, "num_graphs": total, "shards": shards}
        loaded: dict[str, DecodedShard] = {}
        todo = []
        self._cache_bytes = sum(int(s.get("bytes", 0)) for s in manifest["shards"])
        for shard in manifest["shards"]:
            graphs = self._load_shard(shard) if "sha1" in shard else None
            if graphs is None:
                todo.append(shard)
            else:
                loaded[shard["file"]] = graphs
        if todo:
            # The mapping decision needs the final cache size: estimate it from the shards
            # on hand and the mean built shard so far, so each shard loads as it lands.
            kept = self._cache_bytes - sum(int(s.get("bytes", 0)) for s in todo)
            built: dict[str, dict[str, Any]] = {}

            def load_built(entry: dict[str, Any]) -> None:
                built[entry["file"]] = entry
                mean = sum(e["bytes"] for e in built.values()) / len(built)
                self._cache_bytes = kept + int(mean * len(todo))
                # Just written (atomically) from the bytes its checksum was taken of: the
                # size is checked, the checksum is left to the cache's next opening.
                graphs = self._load_shard(entry, warn=False, verify=False)
                if graphs is None:
                    raise RuntimeError(f"shard {self.cache_dir / entry['file']} unreadable")
                loaded[entry["file"]] = graphs

            wall, cpu, self._builder_cpu_s = time.perf_counter(), time.process_time(), 0.0
            self._build(todo, workers, progress, load_built)
            self.build_report = {
                "scenes": sum(s["count"] for s in todo),
                "shards": len(todo),
                "workers": min(workers, len(todo)),
                "wall_s": time.perf_counter() - wall,
                "builder_cpu_s": self._builder_cpu_s,
                "parent_cpu_s": time.process_time() - cpu,
            }
            manifest["shards"] = [built.get(s["file"], s) for s in manifest["shards"]]
            self._cache_bytes = sum(int(s.get("bytes", 0)) for s in manifest["shards"])
            text = json.dumps({"format": SHARD_FORMAT, **manifest}, indent=1)
            atomic_write_bytes(self.cache_dir / MANIFEST, text.encode())
        self._shards = [loaded[s["file"]] for s in manifest["shards"]]
        self._where = [(j, i) for j, shard in enumerate(self._shards) for i in range(len(shard))]

    def _read_manifest(self) -> dict[str, Any] | None:
        path = self.cache_dir / MANIFEST
        if not path.exists():
            return None
        try:
            manifest = json.loads(path.read_text())
            shards = manifest["shards"]
            ok = (
                manifest.get("format") == SHARD_FORMAT
                and manifest["key"] == self.key
                and manifest["num_graphs"] == len(self.source)
                and sum(s["count"] for s in shards) == manifest["num_graphs"]
                and all(
                    s["start"] == sum(t["count"] for t in shards[:j]) for j, s in enumerate(shards)
                )
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            warnings.warn(f"unreadable cache manifest {path} ({exc}); rebuilding", stacklevel=3)
            return None
        if not ok:
            warnings.warn(f"stale cache manifest {path}; rebuilding the cache", stacklevel=3)
            return None
        return manifest

    def _load_shard(
        self, shard: dict[str, Any], warn: bool = True, verify: bool = True
    ) -> DecodedShard | None:
        path = self.cache_dir / shard["file"]
        try:
            graphs = read_shard(path, shard, self.mapped, verify)
        except Exception as exc:
            if warn:
                warnings.warn(f"corrupt cache shard {path} ({exc}); rebuilding it", stacklevel=4)
            return None
        return graphs

    def _build(
        self,
        shards: list[dict],
        workers: int,
        progress: bool,
        on_built: Callable[[dict[str, Any]], None],
    ) -> None:
        """Build ``shards`` and pass each one's manifest entry to ``on_built`` as soon as
        its file is in place (the parent loads it while the workers build on)."""
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        tag = f"{os.getpid()}"
        bar = tqdm(
            total=sum(s["count"] for s in shards),
            desc=f"building graphs of {self.source.name}",
            unit="scene",
            disable=not progress,
            leave=False,
        )
        try:
            if workers == 0:
                for shard in shards:
                    args = (self.source, self.graph_kwargs, self.cache_dir, tag, shard)
                    start = time.process_time()
                    entry = build_shard(*args, on_scene=lambda: bar.update(1))
                    self._builder_cpu_s += time.process_time() - start
                    on_built(entry)
            else:
                self._build_parallel(shards, workers, tag, bar, on_built)
        except BaseException:
            for shard in shards:
                (self.cache_dir / shard["file"]).unlink(missing_ok=True)
            for tmp in self.cache_dir.glob(f".*.{tag}.*.tmp"):
                tmp.unlink(missing_ok=True)
            if not any(self.cache_dir.iterdir()):
                self.cache_dir.rmdir()
            raise
        finally:
            bar.close()

    def _build_parallel(
        self,
        shards: list[dict],
        workers: int,
        tag: str,
        bar: tqdm,
        on_built: Callable[[dict[str, Any]], None],
    ) -> None:
        ctx = mp.get_context(self.start_method)
        if self.start_method == "forkserver":
            ctx.set_forkserver_preload(preload_modules(self.source))
        state = {"source": self.source, "graph_kwargs": self.graph_kwargs}
        try:
            payload = pickle.dumps({**state, "folder": self.cache_dir, "tag": tag})
        except Exception as exc:
            raise TypeError(
                f"workers > 0 needs a picklable source; {self.source.name}: {exc}"
            ) from exc
        count = min(workers, len(shards))
        init = (list(sys.path), payload, os.getpid(), max(1, usable_cpus() // count))
        with ProcessPoolExecutor(count, ctx, worker_init, init) as pool:
            try:
                for future in as_completed([pool.submit(worker_build, s) for s in shards]):
                    status, result = future.result()
                    if status == "scene_error":
                        raise scene_error(*result)
                    entry, cpu_s = result
                    self._builder_cpu_s += cpu_s
                    bar.update(entry["count"])
                    on_built(entry)
            except BrokenProcessPool as exc:
                raise RuntimeError(
                    f"a worker building {self.source.name} died: killed, out of memory, or it "
                    "could not start (each worker re-runs the main script, which must be a "
                    "file, not stdin, with its top-level code under "
                    '`if __name__ == "__main__":`; a worker\'s own error is printed above); '
                    "workers=0 builds in this process"
                ) from exc
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)  # no shard lands after cleanup
                raise
