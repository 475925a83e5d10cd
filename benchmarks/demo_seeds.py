"""The demo's recipe on several seeds: is FOKD's gain over the mapless model a lucky seed?

For each seed it runs exactly what ``fokd demo --seed S`` trains
(:func:`fokd_pyg.demo.demo_settings`: the synthetic town ``synthetic:scenes=1200,seed=S``,
validation on the town seeded ``S + 1000``, the backbone's ``"default"`` recipe) and
prints the teacher / mapless / FOKD metrics per seed, their means and the gap closed.
Results: ``benchmarks/results/demo_seeds.json`` (``--out`` for another file), with the
settings, the per-seed wall times and the machine's load average.

The recipe was fixed on a tuning split (training towns seeded 7, validation seeded
2007), not on the seeds run here.

    python benchmarks/demo_seeds.py --seeds 0,1,2 --threads 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import asdict
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated (default: 0,1,2)")
    parser.add_argument("--scenes", type=int, default=None, help="training scenes (demo's)")
    parser.add_argument("--backbone", default="track-mlp")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    parser.add_argument("--root", type=Path, default=Path("runs/demo_seeds"), help="run folders")
    parser.add_argument("--out", type=Path, default=RESULTS / "demo_seeds.json")
    args = parser.parse_args(argv)

    import torch
    from results_file import write_json

    from fokd_pyg.demo import demo_settings
    from fokd_pyg.evaluate import format_metrics
    from fokd_pyg.training.experiment import compare, gap_closed

    torch.set_num_threads(args.threads)
    seeds = [int(s) for s in args.seeds.split(",")]
    per_seed: dict[str, dict] = {}
    settings: dict = {}
    for seed in seeds:
        base, val_spec, options = demo_settings(
            args.scenes, seed, backbone=args.backbone, threads=args.threads, out=args.root
        )
        base.progress = False
        start = time.perf_counter()
        runs = compare(base, val_spec, args.root / f"seed{seed}", distill_options=options)
        metrics = {name: run["metrics"] for name, run in runs.items()}
        per_seed[str(seed)] = {
            "data": base.data,
            "val_data": val_spec,
            "metrics": metrics,
            "gap_closed": runs["FOKD"]["gap_closed"],
            "train_seconds": {name: run["seconds"] for name, run in runs.items()},
            "wall_seconds": time.perf_counter() - start,
        }
        settings = {
            "train": {k: v for k, v in asdict(base).items() if k not in ("data", "seed", "out")},
            "distill": options,
        }
        print(f"== seed {seed}: {base.data}, validation {val_spec} ==")
        print(format_metrics(metrics))
    names = list(next(iter(per_seed.values()))["metrics"])
    keys = list(next(iter(per_seed.values()))["metrics"]["teacher"])
    mean = {
        name: {k: statistics.fmean(s["metrics"][name][k] for s in per_seed.values()) for k in keys}
        for name in names
    }
    wins = {
        k: sum(s["metrics"]["FOKD"][k] < s["metrics"]["mapless"][k] for s in per_seed.values())
        for k in keys
    }
    closed = gap_closed(mean["teacher"], mean["mapless"], mean["FOKD"])
    print(f"== mean over seeds {args.seeds} ==")
    print(format_metrics(mean))
    print("gap closed by FOKD (seed means): " + ", ".join(
        f"{k} {v * 100:.0f} %" if v is not None else f"{k} n/a" for k, v in closed.items()
    ))  # fmt: skip
    print("seeds where FOKD beats mapless: " + ", ".join(
        f"{k} {n}/{len(seeds)}" for k, n in wins.items()
    ))  # fmt: skip
    result = {
        "benchmark": "demo_seeds",
        "backbone": args.backbone,
        "seeds": seeds,
        "settings": settings,
        "per_seed": per_seed,
        "mean": mean,
        "gap_closed_of_means": closed,
        "fokd_beats_mapless_seeds": wins,
        "threads": args.threads,
        "load_average_at_end": list(os.getloadavg()),
        "cpus": os.cpu_count(),
    }
    write_json(args.out, result, default=str)
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
