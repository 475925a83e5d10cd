"""Data benchmark: synthetic scenes per second and Scene -> HeteroData graphs per second.

Single process, one thread. Two measurements, each with a baseline from the same run:

* **Synthetic scenes/s**: ``SyntheticTown`` scenes generated per second once the road
  networks are built (their one-off build time is reported apart). Target >= 200/s.
* **Graph building**: ``build_graph`` on synthetic scenes of about 20 agents and 1,000
  lane segments, median milliseconds per scene. Target <= 2 ms (the official HiVT
  preprocessing takes about 35 ms per Argoverse scene on this kind of machine). Baseline: a
  naive reference that builds the same lane->agent and proxy->agent radius edges with a
  Python loop over agents and segments; the run checks both give the same edges and
  prints the speed ratio.

* **Argoverse 2 reading** (``--only av2`` runs just this one and keeps the others'
  figures in the file): ``load_scenario`` of the real scenario in
  ``$FOKD_DATA/argoverse2/motion_forecasting`` with the direct reader (pyarrow + json)
  against ``reader="av2"`` (av2's loaders), alternating one call of each, after a check
  that both give equal scenes. Target: direct >= 5x as fast. Needs the ``av2`` extra.

Wall-clock and CPU (process) times are both recorded: on a shared machine the CPU
time is the steadier figure. Results go to ``benchmarks/results/data.json``.

    .venv/bin/python benchmarks/bench_data.py
    .venv/bin/python benchmarks/bench_data.py --scenes 100 --quick
    .venv/bin/python benchmarks/bench_data.py --only av2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from results_file import provenance, write_json

from fokd_pyg.data.argoverse2 import load_scenario
from fokd_pyg.data.source import data_root
from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.graph import build_graph, scene_frame
from fokd_pyg.scene import Scene

RESULTS = Path(__file__).resolve().parent / "results" / "data.json"
HIVT_PREPROCESS_MS = 35.0


def _timed(fn: Any, repeats: int) -> tuple[float, float]:
    """Best wall and best CPU seconds of ``repeats`` calls of ``fn``."""
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return min(wall), min(cpu)


def naive_radius_edges(scene: Scene, radius: float = 50.0) -> tuple[set, set]:
    """Reference: (lane, agent) and (proxy, agent) pairs closer than ``radius``, with a
    Python loop over agents and nodes (scene frame, same rules as :func:`build_graph`)."""
    origin, theta = scene_frame(scene)
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, s], [-s, c]])
    cur = scene.historical_steps - 1
    keep = [i for i in range(scene.num_agents) if scene.valid[i, : scene.historical_steps].any()]
    agents = [(k, rot @ (scene.positions[i, cur] - origin)) for k, i in enumerate(keep)]
    agents = [(k, p) for k, p in agents if scene.valid[keep[k], cur]]
    lanes = [rot @ (p - origin) for p in scene.lane_start.astype(np.float64)]
    lane_edges = set()
    for k, p in agents:
        for j, q in enumerate(lanes):
            if (q[0] - p[0]) ** 2 + (q[1] - p[1]) ** 2 < radius * radius:
                lane_edges.add((j, k))
    proxies = []
    for k, i in enumerate(keep):
        for t in range(1, scene.historical_steps):
            if scene.valid[i, t] and scene.valid[i, t - 1]:
                proxies.append((k, rot @ (scene.positions[i, t - 1] - origin)))
    proxy_edges = set()
    for k, p in agents:
        for j, (owner, q) in enumerate(proxies):
            if owner != k and (q[0] - p[0]) ** 2 + (q[1] - p[1]) ** 2 < radius * radius:
                proxy_edges.add((j, k))
    return lane_edges, proxy_edges


def _graph_scenes(count: int) -> list[Scene]:
    """Synthetic scenes nearest to 20 agents and 1,000 lane segments."""
    pool = SyntheticTown(scenes=400, seed=11)
    scenes = [pool[i] for i in range(len(pool))]
    cost = [abs(s.num_agents - 20) / 20 + abs(s.num_lanes - 1000) / 1000 for s in scenes]
    return [scenes[i] for i in np.argsort(cost)[:count]]


def bench_synthetic(num: int, repeats: int) -> dict[str, Any]:
    town = SyntheticTown(scenes=num, seed=0)
    w, c = time.perf_counter(), time.process_time()
    for t in range(town.towns):
        town.town(t)
    build = {"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c}
    wall, cpu = _timed(lambda: [town[i] for i in range(num)], repeats)
    av2 = SyntheticTown(scenes=num, seed=0, timing="av2")
    av2._towns = town._towns  # same road networks: same seed
    wall2, cpu2 = _timed(lambda: [av2[i] for i in range(num)], 1)
    return {
        "scenes": num,
        "towns": town.towns,
        "town_build_s": build,
        "av1_scenes_per_s_wall": num / wall,
        "av1_scenes_per_s_cpu": num / cpu,
        "av2_scenes_per_s_wall": num / wall2,
        "av2_scenes_per_s_cpu": num / cpu2,
        "target_scenes_per_s": 200,
    }


def bench_graphs(count: int, repeats: int) -> dict[str, Any]:
    scenes = _graph_scenes(count)
    per_scene, per_scene_cpu = [], []
    for scene in scenes:
        wall, cpu = _timed(lambda s=scene: build_graph(s), repeats)
        per_scene.append(wall)
        per_scene_cpu.append(cpu)
    naive = []
    for scene in scenes[: max(1, count // 4)]:
        graph = build_graph(scene, prune_lanes=False)
        ref_lane, ref_proxy = naive_radius_edges(scene)
        lane = {tuple(e) for e in graph["lane", "to", "agent"].edge_index.T.tolist()}
        proxy = {tuple(e) for e in graph["proxy", "to", "agent"].edge_index.T.tolist()}
        if lane != ref_lane or proxy != ref_proxy:
            raise AssertionError(f"{scene.scene_id}: naive edges differ from build_graph")
        naive.append(_timed(lambda s=scene: naive_radius_edges(s), 1)[0])
    ms = statistics.median(per_scene) * 1e3
    naive_ms = statistics.median(naive) * 1e3
    return {
        "scenes": len(scenes),
        "agents_mean": float(np.mean([s.num_agents for s in scenes])),
        "lane_segments_mean": float(np.mean([s.num_lanes for s in scenes])),
        "build_graph_ms_median_wall": ms,
        "build_graph_ms_median_cpu": statistics.median(per_scene_cpu) * 1e3,
        "graphs_per_s": 1e3 / ms,
        "naive_loop_edges_ms_median": naive_ms,
        "speedup_vs_naive_loop": naive_ms / ms,
        "speedup_vs_hivt_preprocessing_35ms": HIVT_PREPROCESS_MS / ms,
        "target_ms": 2.0,
    }


def _same_scene(a: Scene, b: Scene) -> bool:
    """Whether two scenes are equal field by field (arrays exactly, dtypes included)."""
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or not np.array_equal(x, y):
                return False
        elif isinstance(x, dict):
            if x.keys() != y.keys() or not all(np.array_equal(x[k], y[k]) for k in x):
                return False
        elif x != y:
            return False
    return True


def bench_av2_reader(repeats: int) -> dict[str, Any]:
    """Direct against av2 reading of the shared Argoverse 2 scenario, alternating."""
    root = data_root()
    folder = None if root is None else root / "argoverse2" / "motion_forecasting"
    parquets = sorted(folder.glob("*/scenario_*.parquet")) if folder else []
    if not parquets:
        raise SystemExit("no Argoverse 2 scenario under $FOKD_DATA/argoverse2/motion_forecasting")
    parquet = parquets[0]
    map_json = parquet.with_name(
        "log_map_archive_" + parquet.stem.removeprefix("scenario_") + ".json"
    )
    direct = load_scenario(parquet, map_json, reader="direct")
    reference = load_scenario(parquet, map_json, reader="av2")
    if not _same_scene(direct.scene, reference.scene):
        raise AssertionError(f"{parquet}: the direct reader and av2 give different scenes")
    times: dict[str, list[tuple[float, float]]] = {"direct": [], "av2": []}
    for _ in range(repeats):
        for reader in ("direct", "av2"):
            times[reader].append(
                _timed(lambda r=reader: load_scenario(parquet, map_json, reader=r), 1)
            )
    med = {r: [statistics.median(t[i] for t in v) * 1e3 for i in (0, 1)] for r, v in times.items()}
    best = {r: min(t[0] for t in v) * 1e3 for r, v in times.items()}
    scene = direct.scene
    return {
        "scenario": parquet.parent.name,
        "agents": scene.num_agents,
        "steps": scene.num_steps,
        "lane_segments": scene.num_lanes,
        "scenes_equal": True,
        "calls_each": repeats,
        "direct_ms_median_wall": round(med["direct"][0], 3),
        "direct_ms_median_cpu": round(med["direct"][1], 3),
        "av2_ms_median_wall": round(med["av2"][0], 3),
        "av2_ms_median_cpu": round(med["av2"][1], 3),
        "direct_ms_best_wall": round(best["direct"], 3),
        "av2_ms_best_wall": round(best["av2"], 3),
        "speedup_wall": round(med["av2"][0] / med["direct"][0], 2),
        "speedup_best_wall": round(best["av2"] / best["direct"], 2),
        "speedup_cpu": round(med["av2"][1] / med["direct"][1], 2),
        "target_speedup": 5.0,
    }


def _provenance() -> dict[str, Any]:
    return {**provenance(), "load_1min": round(os.getloadavg()[0], 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=300, help="synthetic scenes per round")
    parser.add_argument("--graphs", type=int, default=40, help="scenes for graph building")
    parser.add_argument("--quick", action="store_true", help="one round instead of three")
    parser.add_argument("--only", choices=["av2"], help="run only this benchmark")
    parser.add_argument("--av2-calls", type=int, default=30, help="calls of each AV2 reader")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.only == "av2":
        try:
            payload = json.loads(args.out.read_text())
        except (OSError, ValueError):
            payload = {}
        av2 = {**_provenance(), **bench_av2_reader(args.av2_calls)}
        payload["argoverse2_reading"] = av2
        write_json(args.out, payload)
        print(
            f"Argoverse 2 scenario ({av2['agents']} agents, {av2['lane_segments']} lane "
            f"segments): direct {av2['direct_ms_median_wall']:.1f} ms, av2 "
            f"{av2['av2_ms_median_wall']:.1f} ms (wall medians): x{av2['speedup_wall']:.1f} "
            f"wall, x{av2['speedup_cpu']:.1f} CPU, x{av2['speedup_best_wall']:.1f} best wall "
            f"(target 5x); written {args.out}"
        )
        return
    repeats = 1 if args.quick else 3
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    synth = bench_synthetic(args.scenes, repeats)
    graphs = bench_graphs(args.graphs, 3 if args.quick else 7)
    payload = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_1min": load},
        "synthetic": synth,
        "graph_building": graphs,
    }
    try:  # keep the Argoverse 2 figures of an earlier --only av2 run
        payload["argoverse2_reading"] = json.loads(args.out.read_text())["argoverse2_reading"]
    except (OSError, ValueError, KeyError):
        pass
    write_json(args.out, payload)
    print(
        f"synthetic scenes/s (av1): {synth['av1_scenes_per_s_wall']:.0f} wall, "
        f"{synth['av1_scenes_per_s_cpu']:.0f} cpu (target 200); av2: "
        f"{synth['av2_scenes_per_s_wall']:.0f} wall; towns built in "
        f"{synth['town_build_s']['wall_s']:.2f} s"
    )
    print(
        f"build_graph ({graphs['agents_mean']:.0f} agents, {graphs['lane_segments_mean']:.0f} "
        f"lane segments): {graphs['build_graph_ms_median_wall']:.2f} ms median "
        f"(target 2 ms); naive loop edges {graphs['naive_loop_edges_ms_median']:.1f} ms -> "
        f"x{graphs['speedup_vs_naive_loop']:.0f}; vs HiVT preprocessing 35 ms -> "
        f"x{graphs['speedup_vs_hivt_preprocessing_35ms']:.0f}"
    )
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
