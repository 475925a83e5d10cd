"""Benchmark the cached graph dataset: build time with workers, reopen time, access speed.

Processes a whole split (default: Argoverse 1 mini train, 3,552 scenes) into a fresh
cache with ``--workers`` processes, and in the same run a ``--baseline-scenes`` prefix
of it with 0 workers, so that the two rates come from the same machine state. Then it
reopens the cache (load + checksum + decode of every shard), reads every graph and runs
one shuffled ``DataLoader`` epoch in this process and one with 2 loader workers, and
reopens it memory-mapped. Results go to ``benchmarks/results/dataset.json``.

    .venv/bin/python benchmarks/bench_dataset.py              # av1-mini:train, 2 workers
    .venv/bin/python benchmarks/bench_dataset.py --source synthetic:scenes=500
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.source import SceneSource
from fokd_pyg.scene import Scene

RESULTS = Path(__file__).resolve().parent / "results" / "dataset.json"


class Prefix:
    """The first ``size`` scenes of a source, as a source of its own."""

    def __init__(self, source: SceneSource, size: int) -> None:
        self.source, self.size = source, min(size, len(source))
        self.name = f"{source.name}-first{self.size}"

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, index: int) -> Scene:
        return self.source[index]

    def cache_key(self) -> dict[str, Any]:
        return {"prefix": self.size, "of": self.source.cache_key()}


def rss_mb() -> float:
    """Resident memory of this process in MB (Linux; NaN elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except OSError:
        return float("nan")
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def timed(fn: Any) -> tuple[Any, float]:
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--source", default="av1-mini:train", help="source spec")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline-scenes", type=int, default=512)
    parser.add_argument("--shard-size", type=int, default=256)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="fokd-bench-dataset-") as root:
        base_source = Prefix(open_source(args.source), args.baseline_scenes)
        _, base_s = timed(
            lambda: SceneGraphDataset(
                base_source, root, workers=0, progress=False, shard_size=args.shard_size
            )
        )
        source = open_source(args.source)
        load_before = os.getloadavg()[0]
        ds, build_s = timed(
            lambda: SceneGraphDataset(
                source, root, workers=args.workers, progress=True, shard_size=args.shard_size
            )
        )
        n = len(ds)
        cache_bytes = sum(p.stat().st_size for p in ds.cache_dir.iterdir())
        del ds
        rss0 = rss_mb()
        ds, reopen_s = timed(
            lambda: SceneGraphDataset(source, root, progress=False, shard_size=args.shard_size)
        )
        rss1 = rss_mb()
        order = list(range(n))
        random.Random(0).shuffle(order)
        _, access_s = timed(lambda: [ds[i] for i in order])
        loader = DataLoader(ds, batch_size=32, shuffle=True)
        _, epoch_s = timed(lambda: sum(batch.num_graphs for batch in loader))
        loader = DataLoader(ds, batch_size=32, shuffle=True, num_workers=2)
        _, epoch2_s = timed(lambda: sum(batch.num_graphs for batch in loader))
        mapped, reopen_mmap_s = timed(
            lambda: SceneGraphDataset(source, root, progress=False, mmap=True)
        )
        _, access_mmap_s = timed(lambda: [mapped[i] for i in order])

    base_rate, rate = len(base_source) / base_s, n / build_s
    result = {
        "source": args.source,
        "scenes": n,
        "workers": args.workers,
        "shard_size": args.shard_size,
        "build_s": round(build_s, 2),
        "build_graphs_per_s": round(rate, 1),
        "baseline_scenes": len(base_source),
        "baseline_workers": 0,
        "baseline_s": round(base_s, 2),
        "baseline_graphs_per_s": round(base_rate, 1),
        "speedup_vs_0_workers": round(rate / base_rate, 2),
        "reopen_s": round(reopen_s, 2),
        "reopen_rss_mb": round(rss1 - rss0, 1),
        "cache_mb": round(cache_bytes / 2**20, 1),
        "getitem_ms": round(access_s / n * 1e3, 3),
        "reopen_mmap_s": round(reopen_mmap_s, 2),
        "getitem_mmap_ms": round(access_mmap_s / n * 1e3, 3),
        "loader_epoch_s_batch32": round(epoch_s, 2),
        "loader_epoch_s_batch32_2_loader_workers": round(epoch2_s, 2),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "load_average_at_start": round(load_before, 2),
    }
    print(json.dumps(result, indent=1))
    print(
        f"{args.workers} workers: {n} scenes in {build_s:.1f} s ({rate:.0f} graphs/s); "
        f"0 workers: {base_rate:.0f} graphs/s; ratio {rate / base_rate:.2f}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
