"""Distillation efficacy: teacher vs. mapless baseline vs. FOKD student, same budget.

For each seed it trains a map-based teacher, a mapless baseline and a FOKD student
(distilled from that teacher) with the same epochs, batch size and seed, evaluates all
three on the validation source (focal agents, K = 6) and reports, per metric,

    gap closed = (mapless - FOKD) / (mapless - teacher).

``--ablations`` adds FOKD variants (feature KD only, output KD only, without variational
reweighting, without decay). Results go to
``benchmarks/results/distill_efficacy_<backbone>_<data>.json``.

    python benchmarks/distill_efficacy.py --backbone hivt-64 \
        --data synthetic:scenes=2000 --val-data synthetic:scenes=500,seed=1000 --epochs 8
    python benchmarks/distill_efficacy.py --backbone hivt-64 \
        --data av1-mini:train --val-data av1-mini:val --epochs 8
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import time
from dataclasses import asdict
from pathlib import Path

from torch_geometric.loader import DataLoader

from fokd_pyg.distill.run import DistillOptions, distill
from fokd_pyg.evaluate import evaluate, format_metrics
from fokd_pyg.train import TrainConfig, load_dataset, load_trained, train

RESULTS = Path(__file__).parent / "results"
ABLATIONS = {
    "FOKD": {},
    "FOKD feature-only": {"output_kd": False},
    "FOKD output-only": {"feature_kd": False},
    "FOKD no-VR": {"variational": False},
    "FOKD no-decay": {"decay": False},
}


def gap_closed(teacher: dict, mapless: dict, student: dict) -> dict[str, float | None]:
    """Per metric ``(mapless - student) / (mapless - teacher)`` (None when no gap)."""
    out: dict[str, float | None] = {}
    for key in teacher:
        gap = mapless[key] - teacher[key]
        out[key] = (mapless[key] - student[key]) / gap if abs(gap) > 1e-12 else None
    return out


def run_seed(seed: int, args: argparse.Namespace, root: Path) -> dict:
    base = TrainConfig(
        backbone=args.backbone,
        data=args.data,
        epochs=args.epochs,
        batch_size=args.batch_size,
        seed=seed,
        device=args.device,
        limit=args.limit,
        cache_dir=args.cache_dir,
        preprocess_workers=args.workers,
        threads=args.threads,
        progress=not args.quiet,
    )
    runs: dict[str, dict] = {}

    def timed(name: str, fn) -> Path:  # type: ignore[no-untyped-def]
        out = root / f"seed{seed}" / re.sub(r"\W+", "-", name.lower())
        start = time.perf_counter()
        fn(out)
        runs[name] = {"seconds": time.perf_counter() - start, "ckpt": str(out / "last.pt")}
        print(f"[seed {seed}] {name}: {runs[name]['seconds']:.0f} s", flush=True)
        return out / "last.pt"

    def trained(input: str):  # type: ignore[no-untyped-def]
        return lambda out: train(TrainConfig(**{**asdict(base), "input": input, "out": str(out)}))

    teacher = timed("teacher", trained("map"))
    timed("mapless", trained("mapless"))
    variants = ABLATIONS if args.ablations else {"FOKD": {}}
    for name, flags in variants.items():
        options = DistillOptions(
            teacher=str(teacher),
            lambda_fd=args.lambda_fd,
            lambda_od=args.lambda_od,
            cache_teacher=not args.live_teacher,
            **flags,
        )
        timed(
            name,
            lambda out, o=options: distill(TrainConfig(**{**asdict(base), "out": str(out)}), o),
        )
    val_config = TrainConfig(cache_dir=args.cache_dir, preprocess_workers=args.workers)
    val = load_dataset(args.val_data, val_config, args.val_limit, progress=not args.quiet)
    loader = DataLoader(val, batch_size=32)
    for run in runs.values():
        model, _ = load_trained(run["ckpt"], args.device)
        run["metrics"] = evaluate(model, loader, device=args.device)
    teacher_m, mapless_m = runs["teacher"]["metrics"], runs["mapless"]["metrics"]
    for name, run in runs.items():
        if name.startswith("FOKD"):
            run["gap_closed"] = gap_closed(teacher_m, mapless_m, run["metrics"])
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", default="hivt-64")
    parser.add_argument("--data", default="synthetic:scenes=2000")
    parser.add_argument("--val-data", default="synthetic:scenes=500,seed=1000")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seeds", default="0", help="comma-separated, e.g. 0,1,2")
    parser.add_argument("--limit", type=int, default=None, help="first N training scenes")
    parser.add_argument("--val-limit", type=int, default=None)
    parser.add_argument("--lambda-fd", default="hivt-fd")
    parser.add_argument("--lambda-od", default="hivt-od")
    parser.add_argument("--ablations", action="store_true")
    parser.add_argument("--live-teacher", action="store_true", help="no teacher cache")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2, help="preprocessing workers")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument("--runs", type=Path, default=Path("runs/efficacy"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    tag = re.sub(r"[^A-Za-z0-9]+", "-", f"{args.backbone}_{args.data.split(':')[0]}").strip("-")
    root = args.runs / tag
    start = time.perf_counter()
    seeds = [int(s) for s in args.seeds.split(",") if s]
    per_seed = {seed: run_seed(seed, args, root) for seed in seeds}
    names = list(per_seed[seeds[0]])
    table = {
        name: {
            key: statistics.mean(per_seed[s][name]["metrics"][key] for s in seeds)
            for key in per_seed[seeds[0]][name]["metrics"]
        }
        for name in names
    }
    print(f"\n{args.backbone} on {args.data} -> {args.val_data}, {args.epochs} epochs, "
          f"seeds {seeds}")  # fmt: skip
    print(format_metrics(table))
    closed = {}
    for name in names:
        if name.startswith("FOKD"):
            closed[name] = gap_closed(table["teacher"], table["mapless"], table[name])
            shown = ", ".join(
                f"{k} {v * 100:.0f} %" if v is not None else f"{k} n/a"
                for k, v in closed[name].items()
            )
            print(f"gap closed by {name}: {shown}")
    result = {
        "config": vars(args) | {"runs": str(args.runs)},
        "seeds": seeds,
        "wall_seconds": time.perf_counter() - start,
        "mean": table,
        "gap_closed": closed,
        "per_seed": {str(k): v for k, v in per_seed.items()},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"distill_efficacy_{tag}.json"
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2, default=str))
    tmp.replace(out)
    print(f"wrote {out} ({result['wall_seconds'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
