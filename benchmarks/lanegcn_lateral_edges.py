"""What LaneGCN's lateral lane edges are worth to its map teacher, on the synthetic town.

The synthetic town's lanes carry their true left / right neighbours (Argoverse 1 mini's
are rebuilt by a geometric rule, docs/data.md). For each seed this trains two LaneGCN
teachers on the same scenes with the same budget and seed: one reading the ``left`` /
``right`` relations of its lane convolution, one with them left empty
(``--model-kwargs '{"lateral_edges": false}'``: the same parameters, no message uses
them); and a mapless LaneGCN as the floor. All are evaluated on held-out town scenes
(focal agents, K = 6). Run folders are reused: finished runs are not trained again,
interrupted ones resume.

    python benchmarks/lanegcn_lateral_edges.py --data synthetic:scenes=2000 \\
        --val-data synthetic:scenes=500,seed=1000 --epochs 8 --seeds 0 --jobs 2 --threads 2

Results: ``benchmarks/results/lanegcn_lateral_edges_<tag>.json`` (per seed and the seed
means; ``lateral_share`` = (without - with) / (mapless - with) on minFDE_6: the share of
the map's gain that needs the lateral edges).
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from datetime import date
from pathlib import Path
from typing import Any

from results_file import commit_label, write_json
from torch_geometric.loader import DataLoader

from fokd_pyg.evaluate import evaluate, format_metrics
from fokd_pyg.training import TrainConfig, load_dataset, load_trained
from fokd_pyg.training.experiment import logged_seconds, train_teachers

RESULTS = Path(__file__).resolve().parent / "results"
#: run name -> (input, model kwargs)
RUNS: dict[str, tuple[str, dict[str, Any]]] = {
    "teacher": ("map", {}),
    "teacher_without_lateral": ("map", {"lateral_edges": False}),
    "mapless": ("mapless", {}),
}


def run_seed(args: argparse.Namespace, seed: int) -> dict[str, dict[str, Any]]:
    """Train (or reuse) the three runs of ``seed`` and evaluate them on ``args.val_data``."""
    root = args.runs / args.tag / f"seed{seed}"
    base = TrainConfig(
        backbone="lanegcn",
        data=args.data,
        epochs=args.epochs,
        lr=args.lr,
        batch_size=args.batch_size,
        seed=seed,
        threads=args.threads,
        cache_dir=args.cache_dir,
        progress=not args.quiet,
    )
    configs = [
        replace(base, input=inp, model_kwargs=kwargs, out=str(root / name))
        for name, (inp, kwargs) in RUNS.items()
    ]
    seconds = train_teachers(configs, args.jobs, log=lambda text: print(f"[seed {seed}] {text}"))
    val = load_dataset(args.val_data, base, progress=not args.quiet)
    loader = DataLoader(val, batch_size=base.batch_size)
    rows = {}
    for name, cfg in zip(RUNS, configs, strict=True):
        model, _ = load_trained(Path(cfg.out) / "last.pt")
        rows[name] = {
            "metrics": evaluate(model, loader),
            "seconds": seconds.get(cfg.out, 0.0),
            "train_seconds": logged_seconds(Path(cfg.out)),
        }
    return rows


def lateral_share(rows: dict[str, dict[str, Any]], metric: str = "minFDE_6") -> float | None:
    """(without - with) / (mapless - with) on ``metric``; None when the map gains nothing."""
    with_, without = rows["teacher"][metric], rows["teacher_without_lateral"][metric]
    gain = rows["mapless"][metric] - with_
    return None if gain <= 0 else (without - with_) / gain


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="synthetic:scenes=2000")
    parser.add_argument("--val-data", default="synthetic:scenes=500,seed=1000")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--seeds", default="0", help="comma-separated, e.g. 0,1,2")
    parser.add_argument("--jobs", type=int, default=1, help="runs trained at once")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument("--runs", type=Path, default=Path("runs/lateral_edges"))
    parser.add_argument("--tag", default="synthetic")
    parser.add_argument("--out", type=Path, default=None, help="results file")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    per_seed = {seed: run_seed(args, seed) for seed in seeds}
    names = list(RUNS)
    metrics = list(per_seed[seeds[0]]["teacher"]["metrics"])
    mean = {
        name: {m: statistics.mean(per_seed[s][name]["metrics"][m] for s in seeds) for m in metrics}
        for name in names
    }
    result = {
        "what": "LaneGCN teacher with and without its left / right lane relations, and the "
        "mapless LaneGCN, same data, seed and budget (focal agents, K = 6)",
        "date": date.today().isoformat(),
        "commit": commit_label(),
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "per_seed": {str(s): rows for s, rows in per_seed.items()},
        "mean": mean,
        "lateral_share_minFDE_6": lateral_share(mean),
        "per_seed_lateral_share_minFDE_6": {
            str(s): lateral_share({n: r["metrics"] for n, r in rows.items()})
            for s, rows in per_seed.items()
        },
    }
    out = args.out or RESULTS / f"lanegcn_lateral_edges_{args.tag}.json"
    write_json(out, result, indent=1)
    print(format_metrics(mean))
    print(f"lateral edges' share of the map's minFDE_6 gain: {result['lateral_share_minFDE_6']}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
