"""Model micro-benchmark: parameters, eval latency, training throughput.

For every registered backbone (map-based and mapless): parameter count; eval forward
latency at batch 1 and batch 32 (medians); training scenes/s at batch 32 (forward +
backward + AdamW; each step on the next of ``--train-batches`` distinct batches, as a
training loop sees them: repeating one batch flatters the step by reusing its allocations
and caches). Inputs are Argoverse 1 mini train graphs (../shared/data), or the
synthetic town with --data synthetic. In the same run it measures the machine reference,
fp32 matmul GFLOP/s (1024 x 1024), and reports throughput per 100 GFLOP/s of matmul, so
that numbers compare across machines and across a busy or quiet machine. The official
HiVT figures (measured on a quiet machine at about 320 GFLOP/s) are normalised the same
way and the ratios printed.

    python benchmarks/bench_models.py                    # all backbones, AV1 mini
    python benchmarks/bench_models.py --backbones hivt-64 --quick
    python benchmarks/bench_models.py --official ~/src/HiVT   # + the official code, same run
    python benchmarks/bench_models.py --backbones densetnt --quick --threads 1

DenseTNT's map row is the goal-based teacher: its eval forward includes the goal-set
search (``optimiser_steps`` steps of ``restarts`` parallel searches per focal agent,
recorded in the row's ``goal_search``), its training step does not (training takes the
``K`` most probable goals); its mapless row is the Gaussian regression student.
``--model-kwargs '{"optimiser_steps": 100}'`` times a shorter search. Every backbone's
map row carries ``map_vs_mapless``, the map model's latencies and step over the mapless
model's, both timed in this run.

With ``--official PATH`` (a checkout of github.com/ZikangZhou/HiVT) the official HiVT is
timed in the same run on the same graphs (:mod:`official_hivt`), its weights are loaded
into the library's HiVT to check that both give the same outputs, and the ratios against
it are reported next to the fixed ones. The two are timed interleaved, one call of
each in turn, so that the shared machine's changing load hits both alike.

Writes benchmarks/results/models.json (all backbones), or ``models_<backbones>.json``
for a subset (``--out`` to choose).
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from itertools import cycle
from pathlib import Path

import torch
from results_file import provenance, write_json
from torch import Tensor, nn
from torch_geometric.loader import DataLoader

from fokd_pyg.losses import agent_frame_targets, prediction_loss
from fokd_pyg.nn.registry import BACKBONES, build_backbone
from fokd_pyg.training import TrainConfig, load_dataset
from fokd_pyg.training.objective import PredictionObjective
from fokd_pyg.training.optim import build_optimizer

RESULTS = Path(__file__).parent / "results" / "models.json"
#: Official HiVT on this kind of machine, measured at a ~320 GFLOP/s matmul reference.
OFFICIAL = {
    "hivt-64": {"train_scenes_per_s": 14.5, "eval_b1_ms": 17.2, "eval_b32_s": 0.60},
    "hivt-128": {"train_scenes_per_s": 6.8, "eval_b1_ms": 33.0, "eval_b32_s": 1.25},
}
OFFICIAL_GFLOPS = 320.0


def matmul_gflops(repeats: int = 20) -> float:
    """Median fp32 GFLOP/s of a 1024 x 1024 matmul."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * 1024**3 / statistics.median(times) / 1e9


@dataclass
class Workload:
    """What is timed of one model: an eval forward at batch 1 (``b1(i)`` on the ``i``-th
    distinct scene) and batch 32, and one training step on the next distinct batch
    (``step`` None: eval only); ``compile_s``: seconds spent compiling it beforehand."""

    module: nn.Module
    b1: Callable[[int], object]
    b32: Callable[[], object]
    step: Callable[[], object] | None
    compile_s: float = 0.0


def interleaved_medians(
    fns: list[Callable[[int], object]], repeats: int, warmup: int = 2
) -> list[float]:
    """Median seconds of each of ``fns``, called in turn (``fn(i)``, round ``i``): a
    change in the load of a shared machine hits every function alike."""
    for i in range(warmup):
        for fn in fns:
            fn(i)
    times: list[list[float]] = [[] for _ in fns]
    for i in range(repeats):
        for fn, out in zip(fns, times, strict=True):
            t = time.perf_counter()
            fn(warmup + i)
            out.append(time.perf_counter() - t)
    return [statistics.median(t) for t in times]


def time_workloads(loads: list[Workload], args: argparse.Namespace) -> list[dict]:
    """Eval latencies and training throughput of ``loads``, interleaved call by call."""
    for load in loads:
        load.module.eval()
    with torch.no_grad():
        b1 = interleaved_medians([w.b1 for w in loads], args.repeats * 3)
        b32 = interleaved_medians([lambda _, w=w: w.b32() for w in loads], args.repeats)
    trained = [w for w in loads if w.step is not None]
    for load in trained:
        load.module.train()
    steps = interleaved_medians([lambda _, w=w: w.step() for w in trained], args.train_steps, 1)
    step_of = dict(zip(map(id, trained), steps, strict=True))
    rows = []
    for load, a, b in zip(loads, b1, b32, strict=True):
        row = {"eval_b1_ms": a * 1e3, "eval_b32_s": b}
        if id(load) in step_of:
            c = step_of[id(load)]
            row.update(train_step_b32_s=c, train_scenes_per_s=32 / c)
        rows.append(row)
    return rows


def train_step(
    module: nn.Module, loss: Callable[[object], Tensor], batches: list
) -> Callable[[], None]:
    """One AdamW step of ``module`` on the next of ``batches`` (in a cycle) per call."""
    optimizer, _ = build_optimizer(module)
    stream = cycle(batches)

    def step() -> None:
        value = loss(next(stream))
        optimizer.zero_grad(set_to_none=True)
        value.backward()
        optimizer.step()

    return step


def our_workload(
    model: nn.Module, graphs: list, args: argparse.Namespace, train: bool = True
) -> Workload:
    singles = [next(iter(DataLoader([g], batch_size=1))) for g in graphs[: args.single]]
    batch32 = next(iter(DataLoader(graphs[:32], batch_size=32)))
    objective = PredictionObjective(model)
    batches = list(DataLoader(graphs, batch_size=32))[: args.train_batches]
    return Workload(
        objective,
        lambda i: model(singles[i % len(singles)]),
        lambda: model(batch32),
        train_step(objective, lambda b: objective(b)["loss"], batches) if train else None,
    )


def compiled_workload(model: nn.Module, graphs: list, args: argparse.Namespace) -> Workload:
    """Eval-only workload of a ``compile_network()`` copy of ``model``, compiled before
    return (on every timed scene and the batch of 32, so that no compilation is timed)."""
    compiled = copy.deepcopy(model).eval().compile_network()
    load = our_workload(compiled, graphs, args, train=False)
    start = time.perf_counter()
    with torch.no_grad():
        for i in range(args.single):
            load.b1(i)
        load.b32()
    load.compile_s = time.perf_counter() - start
    return load


def compiled_row(timing: dict, load: Workload, eager: dict) -> dict:
    """The ``compiled`` entry of a result row: latencies, compile seconds, and ratios
    against the eager model timed beside it."""
    return {
        **timing,
        "compile_s": load.compile_s,
        "eval_b1_vs_eager": timing["eval_b1_ms"] / eager["eval_b1_ms"],
        "eval_b32_vs_eager": timing["eval_b32_s"] / eager["eval_b32_s"],
    }


def bench_one(name: str, input: str, graphs: list, args: argparse.Namespace) -> dict:
    torch.manual_seed(0)
    model = build_backbone(name, input, **args.model_kwargs)
    params = sum(p.numel() for p in model.parameters())
    loads = [our_workload(model, graphs, args)]
    if args.compile and hasattr(model, "compile_network"):
        loads.append(compiled_workload(model, graphs, args))
    timing, *compiled = time_workloads(loads, args)
    row = {"backbone": name, "input": input, "parameters": params, **timing}
    if args.model_kwargs:
        row["model_kwargs"] = args.model_kwargs
    if hasattr(model, "optimiser_steps"):  # a goal-based teacher: what its eval searches
        row["goal_search"] = {
            "optimiser_steps": model.optimiser_steps,
            "restarts": model.restarts,
            "objective": model.objective,
        }
    if compiled:
        row["compiled"] = compiled_row(compiled[0], loads[1], timing)
    return row


def ratios(row: dict, ref: dict, scale: float = 1.0) -> dict:
    """Training speed-up and eval latency ratios of ``row`` against ``ref``, with ``ref``
    moved to this machine state by ``scale`` (throughput x scale, latency / scale)."""
    return {
        "train_speedup": row["train_scenes_per_s"] / (ref["train_scenes_per_s"] * scale),
        "eval_b1_ratio": row["eval_b1_ms"] / (ref["eval_b1_ms"] / scale),
        "eval_b32_ratio": row["eval_b32_s"] / (ref["eval_b32_s"] / scale),
    }


def bench_official(name: str, graphs: list, args: argparse.Namespace) -> dict:
    """The official HiVT of the size of backbone ``name`` and the library's map-based HiVT
    with its weights, timed call by call in turn on the same scenes and batches, and the
    largest difference of their outputs."""
    from official_hivt import OfficialHiVT, official_batch, official_modules

    from fokd_pyg.nn.hivt import load_official_state_dict

    models, utils = official_modules(args.official)
    torch.manual_seed(0)
    official = OfficialHiVT(models, int(name.split("-")[1])).eval()
    mine = build_backbone(name, "map").eval()
    load_official_state_dict(mine, official.state_dict())
    batch32 = official_batch(utils, graphs[:32])
    with torch.no_grad():
        y_hat, pi = official(batch32)
        again, _ = official(batch32)  # the official forward must not have changed its input
        ours = mine(next(iter(DataLoader(graphs[:32], batch_size=32))))
    out = {"loc": y_hat[..., :2].transpose(0, 1), "scale": y_hat[..., 2:].transpose(0, 1)}
    diff = max(float((out[k] - ours[k]).abs().max()) for k in out)
    diff = max(diff, float((pi - ours["pi"]).abs().max()))
    if not torch.equal(again, y_hat):
        raise RuntimeError("the official forward changed its input; timing it would be wrong")
    singles = [official_batch(utils, [g]) for g in graphs[: args.single]]
    chunks = [graphs[i : i + 32] for i in range(0, len(graphs) - 31, 32)][: args.train_batches]
    # the official batch and our targets of the same graphs
    batches = [
        (official_batch(utils, chunk), agent_frame_targets(next(iter(DataLoader(chunk, 32)))))
        for chunk in chunks
    ]

    def official_loss(item: tuple) -> Tensor:
        batch, (y, valid) = item
        y_hat, pi = official(batch)
        pred = {"loc": y_hat[..., :2].transpose(0, 1), "scale": y_hat[..., 2:].transpose(0, 1)}
        return prediction_loss({**pred, "pi": pi}, y, valid, "laplace")["loss"]

    load = Workload(
        official,
        lambda i: official(singles[i % len(singles)]),
        lambda: official(batch32),
        train_step(official, official_loss, batches),
    )
    loads = [load, our_workload(mine, graphs, args)]
    if args.compile:
        loads.append(compiled_workload(mine, graphs, args))
    theirs, mine_timing, *compiled = time_workloads(loads, args)
    out = {
        **theirs,
        "ours": mine_timing,
        **ratios(mine_timing, theirs),
        "max_abs_output_difference": diff,
    }
    if compiled:
        out["ours_compiled"] = {
            **compiled_row(compiled[0], loads[2], mine_timing),
            "eval_b1_ratio": compiled[0]["eval_b1_ms"] / theirs["eval_b1_ms"],
            "eval_b32_ratio": compiled[0]["eval_b32_s"] / theirs["eval_b32_s"],
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbones", default=",".join(BACKBONES))
    parser.add_argument("--data", default="av1-mini:train", help="graphs to benchmark on")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=8)
    parser.add_argument("--single", type=int, default=30, help="distinct batch-1 scenes")
    parser.add_argument(
        "--train-batches", type=int, default=4, help="distinct batch-32 training batches"
    )
    parser.add_argument("--quick", action="store_true", help="few repeats (smoke run)")
    parser.add_argument(
        "--out", type=Path, default=None, help="(default: models.json, models_<backbones>.json)"
    )
    parser.add_argument("--cache-dir", default=".cache/fokd", help="graph cache folder")
    parser.add_argument(
        "--model-kwargs",
        type=json.loads,
        default={},
        help="backbone arguments as JSON, e.g. '{\"optimiser_steps\": 100}' (a shorter "
        "DenseTNT goal search: its eval time grows linearly with the steps)",
    )
    parser.add_argument(
        "--official", type=Path, default=None, help="checkout of ZikangZhou/HiVT: time it too"
    )
    parser.add_argument(
        "--compile",
        action="store_true",
        help="also time eval of a compile_network() copy (HiVT), beside the eager model",
    )
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))  # official_hivt.py
    if args.quick:
        args.repeats, args.train_steps, args.single = 3, 2, 5
    names = [b for b in args.backbones.split(",") if b]
    if args.out is None:
        subset = sorted(names) != sorted(BACKBONES)
        args.out = RESULTS.with_name(f"models_{'_'.join(names)}.json") if subset else RESULTS
    torch.set_num_threads(args.threads)

    def graphs_for(backbone: str) -> list:
        """The benchmark's scenes as a run of ``backbone`` builds them (LaneGCN: with the
        rebuilt lane graph and its stored dilated relations)."""
        config = TrainConfig(
            data=args.data,
            cache_dir=args.cache_dir,
            backbone=backbone,
            model_kwargs=args.model_kwargs,
        )
        limit = max(64, 32 * args.train_batches)
        dataset = load_dataset(args.data, config, limit=limit, progress=False)
        return [dataset[i] for i in range(len(dataset))]

    graphs = graphs_for(names[0] if names else "hivt-64")
    agents = sum(g["agent"].num_nodes for g in graphs) / len(graphs)
    lanes = sum(g["lane"].num_nodes for g in graphs) / len(graphs)
    gflops_before = matmul_gflops()
    rows = []
    for name in names:
        graphs = graphs_for(name)
        for input in ("map", "mapless"):
            row = bench_one(name, input, graphs, args)
            if args.official is not None and name.startswith("hivt-") and input == "map":
                row["official_same_run"] = v = bench_official(name, graphs, args)
                print(
                    f"{name} vs official, same run, interleaved: official b1 "
                    f"{v['eval_b1_ms']:.2f} ms, b32 {v['eval_b32_s']:.3f} s, train "
                    f"{v['train_scenes_per_s']:.1f} scenes/s; ours "
                    f"{v['ours']['eval_b1_ms']:.2f} ms, {v['ours']['eval_b32_s']:.3f} s, "
                    f"{v['ours']['train_scenes_per_s']:.1f} scenes/s -> training "
                    f"{v['train_speedup']:.2f}x faster, batch-1 latency "
                    f"{v['eval_b1_ratio']:.2f}x, batch-32 {v['eval_b32_ratio']:.2f}x; same "
                    f"weights, outputs differ by at most {v['max_abs_output_difference']:.1e}",
                    flush=True,
                )
                if "ours_compiled" in v:
                    c = v["ours_compiled"]
                    print(
                        f"{name} compiled network, same run: b1 {c['eval_b1_ms']:.2f} ms "
                        f"({c['eval_b1_ratio']:.2f}x the official), b32 {c['eval_b32_s']:.3f} s "
                        f"({c['eval_b32_ratio']:.2f}x); compiled in {c['compile_s']:.0f} s",
                        flush=True,
                    )
            rows.append(row)
            print(
                f"{name:>10} {input:>8}  params {row['parameters']:>10,}  "
                f"b1 {row['eval_b1_ms']:7.2f} ms  b32 {row['eval_b32_s']:6.3f} s  "
                f"train {row['train_scenes_per_s']:6.1f} scenes/s",
                flush=True,
            )
            if "compiled" in row:
                c = row["compiled"]
                print(
                    f"{'':>10} compiled  b1 {c['eval_b1_ms']:7.2f} ms  b32 {c['eval_b32_s']:6.3f} "
                    f"s  ({c['eval_b1_vs_eager']:.2f}x / {c['eval_b32_vs_eager']:.2f}x eager; "
                    f"compiled in {c['compile_s']:.0f} s)",
                    flush=True,
                )
    gflops = (gflops_before + matmul_gflops()) / 2
    for name in names:
        pair = {r["input"]: r for r in rows if r["backbone"] == name}
        ratio = {
            key: pair["map"][key] / pair["mapless"][key]
            for key in ("eval_b1_ms", "eval_b32_s", "train_step_b32_s")
        }
        pair["map"]["map_vs_mapless"] = ratio
        print(
            f"{name} map over mapless, same run: eval b1 {ratio['eval_b1_ms']:.2f}x, b32 "
            f"{ratio['eval_b32_s']:.2f}x, training step {ratio['train_step_b32_s']:.2f}x",
            flush=True,
        )
    for row in rows:
        row["train_scenes_per_s_per_100gflops"] = row["train_scenes_per_s"] / gflops * 100
        official = OFFICIAL.get(row["backbone"])
        if official and row["input"] == "map":
            scale = gflops / OFFICIAL_GFLOPS  # the official figure, moved to this machine state
            raw = ratios(row, official)
            row["vs_official"] = {
                **ratios(row, official, scale),
                "train_speedup_raw": raw["train_speedup"],
                "eval_b1_ratio_raw": raw["eval_b1_ratio"],
            }
            if "compiled" in row:
                b1 = row["compiled"]["eval_b1_ms"]
                row["vs_official"]["compiled_eval_b1_ratio"] = b1 / (official["eval_b1_ms"] / scale)
                row["vs_official"]["compiled_eval_b1_ratio_raw"] = b1 / official["eval_b1_ms"]
            v = row["vs_official"]
            print(
                f"{row['backbone']} vs official (normalised by matmul reference): training "
                f"{v['train_speedup']:.2f}x faster, batch-1 latency {v['eval_b1_ratio']:.2f}x, "
                f"batch-32 latency {v['eval_b32_ratio']:.2f}x (raw: "
                f"{v['train_speedup_raw']:.2f}x, {v['eval_b1_ratio_raw']:.2f}x)"
            )
    result = {
        **provenance(),
        "machine": {
            "matmul_gflops": gflops,
            "threads": args.threads,
            "torch": torch.__version__,
            "cpu": platform.processor() or platform.machine(),
        },
        "data": {
            "source": args.data,
            "graphs": len(graphs),
            "agents": agents,
            "lanes": lanes,
            "train_batches": args.train_batches,
        },
        "official_reference_gflops": OFFICIAL_GFLOPS,
        "rows": rows,
    }
    print(f"matmul reference {gflops:.0f} GFLOP/s; scenes: {agents:.1f} agents, {lanes:.0f} lanes")
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
