"""Benchmark the cached graph dataset: parallel builds, reopening, access, and training
from a memory-mapped cache.

``builds`` (the default): the graph cache of a whole split (default Argoverse 1 mini
train, 3,552 scenes) built from scratch with 0, 1 and 2 worker processes in the same
run, so that the three come from the same machine state (``--repeats`` rounds, in turn).
Each build is timed from ``SceneGraphDataset(...)`` to its return, on a freshly opened
source: reading the source's file and every scene as a run of ``--backbone`` opens it
(for ``av1-mini`` the lane graph is rebuilt from the geometry only for a backbone that
reads lane edges: ``--backbone lanegcn``; the default, HiVT-64, reads none, as the
official HiVT preprocessing), building the graphs, encoding and writing the shards, and
loading and decoding every shard in the parent (its checksum is checked when the cache
is next opened). The process pool's first start (the forkserver importing torch) is
timed apart, once, before the builds; later pools reuse the server. ``ms per scene per
core`` is wall time x max(1, workers) / scenes. A per-stage split of the in-process cost
on the first shard says where the time goes. Then the cache is reopened (load, checksum
and decode of every shard), every graph read, one shuffled ``DataLoader`` epoch run in
this process and one with 2 loader workers, and the cache reopened memory-mapped.

``--mmap-train N``: builds the cache of ``N`` synthetic scenes with 2 workers, then, in a
child process with the cache memory-mapped, reads every graph once through a shuffled
``DataLoader`` and trains one epoch of the small ``track-mlp`` (``--train-input``,
mapless by default); the child's peak resident memory (and its file-backed part, the
mapped pages) is compared with the cache size on disk.

Both write their part of ``benchmarks/results/dataset.json`` (``builds``,
``mmap_training``), with the date, commit, command and the load average: on a loaded
machine the ratios between worker counts are not final.

    .venv/bin/python benchmarks/bench_dataset.py                     # av1-mini:train
    .venv/bin/python benchmarks/bench_dataset.py --source synthetic:scenes=500
    .venv/bin/python benchmarks/bench_dataset.py --mmap-train 20000
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from results_file import provenance, write_json
from torch_geometric.loader import DataLoader

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.shard_build import build_encoded_shard
from fokd_pyg.data.shard_codec import encode_shard
from fokd_pyg.data.source import FirstScenes, SceneSource, validates_scenes
from fokd_pyg.graph import build_graph
from fokd_pyg.nn.registry import reads_lane_edges
from fokd_pyg.training import TrainConfig, load_dataset

RESULTS = Path(__file__).resolve().parent / "results" / "dataset.json"
REPO = Path(__file__).resolve().parent.parent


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


def load() -> list[float]:
    """The 1, 5 and 15 minute load averages, rounded."""
    return [round(x, 2) for x in os.getloadavg()]


def run_provenance(command: list[str]) -> dict[str, Any]:
    """:func:`provenance` of ``command``, with the machine and torch's threads."""
    return {
        **provenance(command),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "torch_threads": torch.get_num_threads(),
    }


def stage_split(source: SceneSource, count: int) -> dict[str, float]:
    """In-process milliseconds per scene of each build stage on the first ``count`` scenes:
    reading, then graph building and encoding as the builder does it (the shard at once)
    and graph by graph (``build_graph`` then ``encode_shard``), then serialising."""
    indices = range(min(count, len(source)))
    scenes, read_s = timed(lambda: [source[i] for i in indices])
    validate = not validates_scenes(source)  # as the builder: checked once
    graphs, graph_s = timed(lambda: [build_graph(s, validate=validate) for s in scenes])
    _, encode_s = timed(lambda: encode_shard(graphs))
    shard, at_once_s = timed(lambda: build_encoded_shard(scenes, validate=validate))
    _, save_s = timed(lambda: torch.save(shard, io.BytesIO()))
    n = len(scenes)
    return {
        "scenes": n,
        "read_scene_ms": round(read_s / n * 1e3, 3),
        "build_encoded_shard_ms": round(at_once_s / n * 1e3, 3),
        "graph_by_graph_build_graph_ms": round(graph_s / n * 1e3, 3),
        "graph_by_graph_encode_ms": round(encode_s / n * 1e3, 3),
        "serialise_ms": round(save_s / n * 1e3, 3),
    }


def bench_builds(args: argparse.Namespace) -> dict[str, Any]:
    lane_edges = reads_lane_edges(args.backbone)
    source = open_source(args.source, lane_edges=lane_edges)
    n = len(source)
    result: dict[str, Any] = {
        "source": args.source,
        "backbone": args.backbone,
        "lane_graph": lane_edges,
        "scenes": n,
        "shard_size": args.shard_size,
    }
    result["load_average_at_start"] = load()
    result["stages_in_process"] = stage_split(source, args.shard_size)
    with tempfile.TemporaryDirectory(prefix="fokd-bench-dataset-") as root:
        warm = FirstScenes(source, args.shard_size)  # one shard: starts the forkserver
        _, result["pool_first_start_s"] = timed(
            lambda: SceneGraphDataset(warm, Path(root) / "warm", workers=1, progress=False)
        )
    runs: dict[int, list[float]] = {w: [] for w in args.workers}
    cpus: dict[int, list[float]] = {w: [] for w in args.workers}
    loads: dict[int, list[float]] = {w: [] for w in args.workers}
    for _ in range(args.repeats):
        for workers in args.workers:
            with tempfile.TemporaryDirectory(prefix="fokd-bench-dataset-") as root:
                loads[workers].append(os.getloadavg()[0])
                # A fresh source each time: its file is read inside the timed build, as
                # in a first build (the workers read it themselves either way).
                fresh = open_source(args.source, lane_edges=lane_edges)
                ds, wall = timed(
                    lambda w=workers, r=root, f=fresh: SceneGraphDataset(
                        f, r, workers=w, progress=False, shard_size=args.shard_size
                    )
                )
                report = ds.build_report or {}
                del ds
            runs[workers].append(wall)
            cpu = report["builder_cpu_s"] + (report["parent_cpu_s"] if workers else 0.0)
            cpus[workers].append(cpu)
            print(
                f"workers={workers}: {n} scenes in {wall:.2f} s, {cpu:.2f} CPU s "
                f"(load {load()[0]})",
                flush=True,
            )
    builds = {}
    for workers, walls in runs.items():
        wall, cpu = statistics.median(walls), statistics.median(cpus[workers])
        builds[str(workers)] = {
            "wall_s": [round(w, 2) for w in walls],
            "median_wall_s": round(wall, 2),
            "graphs_per_s": round(n / wall, 1),
            "ms_per_scene_per_core": round(wall * max(1, workers) / n * 1e3, 3),
            "cpu_s": [round(c, 2) for c in cpus[workers]],
            "cpu_ms_per_scene": round(cpu / n * 1e3, 3),
            "load_average_1min_before": [round(x, 2) for x in loads[workers]],
        }
    result["by_workers"] = builds
    median = {w: statistics.median(v) for w, v in runs.items()}
    ratios = {}
    for a, b in ((2, 1), (1, 0), (2, 0)):
        if a in median and b in median:
            ratios[f"{a}_workers_vs_{b}"] = round(median[b] / median[a], 2)
    result["speedup"] = ratios
    cpu_ms = {w: statistics.median(v) / n * 1e3 for w, v in cpus.items()}
    if 0 in cpu_ms:
        # CPU time per scene does not depend on how the machine is shared; more of it
        # with workers than in-process is what parallel building costs on top.
        result["cpu_per_scene_vs_0_workers"] = {
            f"{w}_workers": round(ms / cpu_ms[0], 3) for w, ms in cpu_ms.items() if w
        }
    result["load_average_at_end"] = load()
    result["note"] = (
        "on a machine shared with other jobs (load average above) the wall-clock ratios "
        "between worker counts are not final. ms_per_scene_per_core = wall x max(1, "
        "workers) / scenes, the whole build: reading the source file and the scenes (for "
        "av1-mini the lane graph rebuild only when lane_graph is true), building the "
        "graphs, encoding and writing the shards, loading them in the parent. cpu_s: CPU "
        "time of the builders (the workers, or this process for 0 workers) plus, with "
        "workers, this process's"
    )
    result.update(bench_access(source, args.shard_size))
    return result


def bench_access(source: SceneSource, shard_size: int) -> dict[str, Any]:
    """Reopen, random access, loader epochs and memory-mapped reopen of ``source``'s cache."""
    with tempfile.TemporaryDirectory(prefix="fokd-bench-dataset-") as root:
        ds = SceneGraphDataset(source, root, progress=False, shard_size=shard_size)
        n = len(ds)
        cache_bytes = sum(p.stat().st_size for p in ds.cache_dir.iterdir())
        del ds
        rss0 = rss_mb()
        ds, reopen_s = timed(lambda: SceneGraphDataset(source, root, progress=False))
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
    return {
        "cache_mb": round(cache_bytes / 2**20, 1),
        "reopen_s": round(reopen_s, 2),
        "reopen_rss_mb": round(rss1 - rss0, 1),
        "getitem_ms": round(access_s / n * 1e3, 3),
        "reopen_mmap_s": round(reopen_mmap_s, 2),
        "getitem_mmap_ms": round(access_mmap_s / n * 1e3, 3),
        "loader_epoch_s_batch32": round(epoch_s, 2),
        "loader_epoch_s_batch32_2_loader_workers": round(epoch2_s, 2),
    }


#: The child that trains from the mapped cache: prints its peak RSS (``VmHWM``: not
#: ``ru_maxrss``, which Linux carries over from the parent through fork and exec) and the
#: peaks of its anonymous and file-backed resident memory, sampled every 0.2 s.
_TRAIN_CHILD = """\
import json, sys, threading, time
from fokd_pyg.training import TrainConfig, train
peaks = {"RssAnon": 0, "RssFile": 0, "VmHWM": 0}
def status():
    now = {}
    for line in open("/proc/self/status"):
        key, _, value = line.partition(":")
        if key in peaks:
            now[key] = int(value.split()[0]) * 1024
    return now
def sample():
    while True:
        for key, value in status().items():
            peaks[key] = max(peaks[key], value)
        time.sleep(0.2)
config = TrainConfig(**json.loads(sys.argv[1]))
out = {"before_data": status()}  # torch, PyG and the library imported, no data yet
threading.Thread(target=sample, daemon=True).start()
if int(sys.argv[2]):  # first one shuffled pass over every graph, no model
    from torch_geometric.loader import DataLoader
    from fokd_pyg.training import load_dataset
    dataset = load_dataset(config.data, config, progress=False)
    start = time.perf_counter()
    sum(b.num_graphs for b in DataLoader(dataset, batch_size=config.batch_size, shuffle=True))
    out["loader_epoch_s"] = time.perf_counter() - start
    out["loader_peak_rss_bytes"] = status()["VmHWM"]
    out["loader_peaks"] = dict(peaks)
    del dataset
start = time.perf_counter()
train(config)
out["train_s"] = time.perf_counter() - start
out["peak_rss_bytes"] = status()["VmHWM"]
print(json.dumps({**out, **peaks}))
"""


def bench_mmap_training(args: argparse.Namespace) -> dict[str, Any]:
    spec = f"synthetic:scenes={args.mmap_train}"
    result: dict[str, Any] = {"source": spec, "load_average_at_start": load()}
    with tempfile.TemporaryDirectory(prefix="fokd-bench-mmap-") as root:
        cache = Path(root) / "cache"
        config = {
            "backbone": "track-mlp",
            "input": args.train_input,
            "data": spec,
            "epochs": 1,
            "cache_dir": str(cache),
            "cache_mmap": "on",
            "out": str(Path(root) / "run"),
            "threads": args.train_threads,
            "progress": False,
        }
        build = TrainConfig(**config, preprocess_workers=2)  # the training's graph kwargs
        _, result["build_s"] = timed(lambda: load_dataset(spec, build, progress=True))
        cache_bytes = sum(p.stat().st_size for p in cache.rglob("shard-*.pt"))
        # ds[i] from the mapped (pread) cache against the cache in memory, same sample
        order = random.Random(0).sample(range(args.mmap_train), min(2000, args.mmap_train))
        for mode in ("off", "on", "off", "on"):
            ds = load_dataset(spec, TrainConfig(**{**config, "cache_mmap": mode}), progress=False)
            _, access_s = timed(lambda d=ds: [d[i] for i in order])
            result.setdefault(f"getitem_ms_mmap_{mode}", []).append(
                round(access_s / len(order) * 1e3, 3)
            )
            del ds
        child = subprocess.run(
            [sys.executable, "-c", _TRAIN_CHILD, json.dumps(config), "1"],
            capture_output=True,
            text=True,
            check=False,
        )
        if child.returncode != 0:
            raise RuntimeError(f"training child failed:\n{child.stderr[-4000:]}")
        trained = json.loads(child.stdout.strip().splitlines()[-1])
    peak = trained["peak_rss_bytes"]
    result.update(
        {
            "scenes": args.mmap_train,
            "build_s": round(result["build_s"], 1),
            "train_epoch_s": round(trained["train_s"], 1),
            "train_config": {k: v for k, v in config.items() if k not in ("cache_dir", "out")},
            "cache_mb": round(cache_bytes / 2**20, 1),
            "train_peak_rss_mb": round(peak / 2**20, 1),
            "peak_rss_over_cache": round(peak / cache_bytes, 3),
            "rss_before_data_mb": {
                k: round(v / 2**20, 1) for k, v in trained["before_data"].items()
            },
            "loader_epoch_s": round(trained["loader_epoch_s"], 1),
            "loader_epoch_peak_rss_mb": round(trained["loader_peak_rss_bytes"] / 2**20, 1),
            "loader_epoch_peak_rss_file_mb": round(trained["loader_peaks"]["RssFile"] / 2**20, 1),
            "train_peak_rss_anon_mb": round(trained["RssAnon"] / 2**20, 1),
            "train_peak_rss_file_mb": round(trained["RssFile"] / 2**20, 1),
            "load_average_at_end": load(),
            "note": (
                "peak RSS of the training process (VmHWM), which opens the built cache "
                "memory-mapped and trains one epoch: it includes the interpreter, torch and "
                "the model, and whatever cache pages it keeps mapped (file-backed); the "
                "anonymous and file-backed peaks are sampled every 0.2 s; rss_before_data: "
                "after the imports, before any data"
            ),
        }
    )
    return result


def write_part(out: Path, key: str, part: dict[str, Any]) -> None:
    """Replace ``key`` of the results file, keeping its other parts; atomic."""
    try:
        content = json.loads(out.read_text())
    except (OSError, ValueError):
        content = {}
    content = {k: v for k, v in content.items() if k.startswith("builds") or k == "mmap_training"}
    content[key] = part
    write_json(out, content, indent=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--source", default="av1-mini:train", help="source spec")
    parser.add_argument(
        "--backbone", default="hivt-64", help="open the source as a run of it would"
    )
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--repeats", type=int, default=1, help="rounds of the builds")
    parser.add_argument("--shard-size", type=int, default=256)
    parser.add_argument("--mmap-train", type=int, metavar="N", help="the mmap training run")
    parser.add_argument("--train-threads", type=int, default=2)
    parser.add_argument("--train-input", default="mapless", choices=["map", "mapless"])
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    info = run_provenance(sys.argv)
    if args.mmap_train:
        key, part = "mmap_training", {**info, **bench_mmap_training(args)}
    else:
        key = "builds" if args.backbone == "hivt-64" else f"builds_{args.backbone}"
        part = {**info, **bench_builds(args)}
    print(json.dumps(part, indent=1))
    write_part(args.out, key, part)


if __name__ == "__main__":
    main()
