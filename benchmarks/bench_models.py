"""Model micro-benchmark: parameters, eval latency, training throughput.

For every registered backbone (map-based and mapless): parameter count; eval forward
latency at batch 1 and batch 32 (medians); training scenes/s at batch 32 (forward +
backward + AdamW). Inputs are Argoverse 1 mini train graphs (../shared/data), or the
synthetic town with --data synthetic. In the same run it measures the machine reference,
fp32 matmul GFLOP/s (1024 x 1024), and reports throughput per 100 GFLOP/s of matmul, so
that numbers compare across machines and across a busy or quiet machine. The official
HiVT figures (ANCHORS.md, quiet machine at about 320 GFLOP/s) are normalised the same
way and the ratios printed.

    python benchmarks/bench_models.py                    # all backbones, AV1 mini
    python benchmarks/bench_models.py --backbones hivt-64 --quick

Writes benchmarks/results/models.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.nn.registry import BACKBONES, build_backbone
from fokd_pyg.objective import PredictionObjective
from fokd_pyg.optim import build_optimizer
from fokd_pyg.train import TrainConfig, load_dataset

RESULTS = Path(__file__).parent / "results" / "models.json"
#: Official HiVT on this kind of machine (ANCHORS.md), measured at a ~320 GFLOP/s reference.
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


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_one(name: str, input: str, graphs: list, args: argparse.Namespace) -> dict:
    torch.manual_seed(0)
    model = build_backbone(name, input)
    params = sum(p.numel() for p in model.parameters())
    model.eval()
    singles = [next(iter(DataLoader([g], batch_size=1))) for g in graphs[: args.single]]
    batch32 = next(iter(DataLoader(graphs[:32], batch_size=32)))
    with torch.no_grad():
        it = iter(range(10**9))
        b1 = median_time(lambda: model(singles[next(it) % len(singles)]), args.repeats * 3)
        b32 = median_time(lambda: model(batch32), args.repeats)
    objective = PredictionObjective(model).train()
    optimizer, _ = build_optimizer(objective)

    def step() -> None:
        loss = objective(batch32)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    train_s = median_time(step, args.train_steps, warmup=1)
    return {
        "backbone": name,
        "input": input,
        "parameters": params,
        "eval_b1_ms": b1 * 1e3,
        "eval_b32_s": b32,
        "train_step_b32_s": train_s,
        "train_scenes_per_s": 32 / train_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbones", default=",".join(BACKBONES))
    parser.add_argument("--data", default="av1-mini:train", help="graphs to benchmark on")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=5)
    parser.add_argument("--single", type=int, default=30, help="distinct batch-1 scenes")
    parser.add_argument("--quick", action="store_true", help="few repeats (smoke run)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.train_steps, args.single = 3, 2, 5
    torch.set_num_threads(args.threads)
    config = TrainConfig(data=args.data, cache_dir=".cache/fokd")
    dataset = load_dataset(args.data, config, limit=64, progress=False)
    graphs = [dataset[i] for i in range(len(dataset))]
    agents = sum(g["agent"].num_nodes for g in graphs) / len(graphs)
    lanes = sum(g["lane"].num_nodes for g in graphs) / len(graphs)
    gflops_before = matmul_gflops()
    rows = []
    for name in [b for b in args.backbones.split(",") if b]:
        for input in ("map", "mapless"):
            row = bench_one(name, input, graphs, args)
            rows.append(row)
            print(
                f"{name:>10} {input:>8}  params {row['parameters']:>10,}  "
                f"b1 {row['eval_b1_ms']:7.2f} ms  b32 {row['eval_b32_s']:6.3f} s  "
                f"train {row['train_scenes_per_s']:6.1f} scenes/s",
                flush=True,
            )
    gflops = (gflops_before + matmul_gflops()) / 2
    for row in rows:
        row["train_scenes_per_s_per_100gflops"] = row["train_scenes_per_s"] / gflops * 100
        official = OFFICIAL.get(row["backbone"])
        if official and row["input"] == "map":
            scale = gflops / OFFICIAL_GFLOPS  # the official figure, moved to this machine state
            row["vs_official"] = {
                "train_speedup": row["train_scenes_per_s"]
                / (official["train_scenes_per_s"] * scale),
                "eval_b1_ratio": row["eval_b1_ms"] / (official["eval_b1_ms"] / scale),
                "eval_b32_ratio": row["eval_b32_s"] / (official["eval_b32_s"] / scale),
                "train_speedup_raw": row["train_scenes_per_s"] / official["train_scenes_per_s"],
                "eval_b1_ratio_raw": row["eval_b1_ms"] / official["eval_b1_ms"],
            }
            v = row["vs_official"]
            print(
                f"{row['backbone']} vs official (normalised by matmul reference): training "
                f"{v['train_speedup']:.2f}x faster, batch-1 latency {v['eval_b1_ratio']:.2f}x, "
                f"batch-32 latency {v['eval_b32_ratio']:.2f}x (raw: "
                f"{v['train_speedup_raw']:.2f}x, {v['eval_b1_ratio_raw']:.2f}x)"
            )
    result = {
        "machine": {
            "matmul_gflops": gflops,
            "threads": args.threads,
            "torch": torch.__version__,
            "cpu": platform.processor() or platform.machine(),
        },
        "data": {"source": args.data, "graphs": len(graphs), "agents": agents, "lanes": lanes},
        "official_reference_gflops": OFFICIAL_GFLOPS,
        "rows": rows,
    }
    print(f"matmul reference {gflops:.0f} GFLOP/s; scenes: {agents:.1f} agents, {lanes:.0f} lanes")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
