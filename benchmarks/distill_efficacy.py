"""Distillation efficacy: teacher vs. mapless baseline vs. FOKD student, same budget.

For each seed it trains a map-based teacher, a mapless baseline and a FOKD student
(distilled from that teacher, teacher cached) with the same epochs, batch size and seed,
evaluates all three on the validation source (focal agents, K = 6) and reports, per
metric, ``gap closed = (mapless - FOKD) / (mapless - teacher)`` on the seed means.
``--ablations`` adds FOKD variants (feature KD only, output KD only, without variational
reweighting, without decay, and the constant-weight grid lambda_fd in {1, 10} x lambda_od
in {0.1, 1} less its cell that is "without decay"; results in ``..._ablations.json``);
``--variants "FOKD,no KD"`` picks students by name (``no KD``: ``L_pred`` alone, the
control of ``--init-from-teacher``). Results:
``benchmarks/results/distill_efficacy_<tag>.json``.
Run folders are reused: finished runs are not trained again, interrupted ones resume.
With ``--lambda-fd`` / ``--lambda-od`` (or ``--no-mode-kd``: output KD without the mode
cross-entropy; ``--mode-matching trajectory``: modes paired by distance; ``--mode-matching winner``:
each teacher sample trains its nearest student mode;
``--num-samples S``: teacher samples per mode and step; ``--init-from-teacher``: students
start from the teacher's shared weights) the students
get folders and a results file of their own (``..._lambda_od-5-0-1-10.json``,
``..._no-mode-kd.json``, ``..._mode_matching-trajectory.json``,
``..._num_samples-8.json``) beside those of the backbone's settings, and the teacher and
mapless runs of the same tag are reused.
``--teacher-epochs 32`` trains the teachers longer than the mapless run and the students
(``teacher-32ep`` folders, ``..._teacher-32ep.json``; the mapless runs are shared). With
``--jobs 2`` and several seeds the teachers of all seeds are trained first, two at a time.
The results file gathers what several invocations trained: the seeds and runs it holds
are kept and tabulated with the new ones (the settings must be the same; the teacher and
mapless runs of a seed found again must give the same metrics). FOKD and its controls
(``self-distilled``, ``no KD``) share one file per tag. ``--trained teacher=FILE
--trained mapless=FILE`` continues a seed from those runs' weights (a checkpoint or the
``weights/*.safetensors`` export) when their run folders are gone, e.g. to add the
self-distillation control to a seed on another machine.

    python benchmarks/distill_efficacy.py --backbone hivt-64 --lr 5e-3 --jobs 2 \
        --data av1-mini:train --val-data av1-mini:val --epochs 12 --threads 2
    python benchmarks/distill_efficacy.py --backbone vectornet --lr 2e-3 --jobs 2 \
        --data av1-mini:train --val-data av1-mini:val --epochs 16 --seeds 0,1,2 \
        --tag vectornet_av1-mini_lr2e-3 --lambda-od 5,0.1@10

A few thousand optimiser steps need a higher peak learning rate than the paper's 5e-4
(set for ~400k steps): with 5e-4, HiVT-64 after 888 steps still predicts the focal
agents barely moving (minFDE_6 21.9 m on AV1 mini val); with 5e-3 it passes constant
velocity within 222 steps.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import time
from pathlib import Path
from typing import Any

from results_file import write_json

from fokd_pyg.distill.output import MODE_MATCHINGS
from fokd_pyg.evaluate import format_metrics
from fokd_pyg.training import TrainConfig
from fokd_pyg.training.comparison_file import merge_per_seed
from fokd_pyg.training.experiment import (
    VARIANTS,
    ablations_for,
    compare,
    gap_closed,
    teacher_config,
    teacher_tag,
    train_teachers,
    weights_tag,
)

RESULTS = Path(__file__).parent / "results"

#: The comparison and its controls: their runs share one results file per tag.
MAIN_VARIANTS = ("FOKD", "self-distilled", "no KD")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", default="hivt-64")
    parser.add_argument("--data", default="synthetic:scenes=2000")
    parser.add_argument("--val-data", default="synthetic:scenes=500,seed=1000")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument(
        "--teacher-epochs", type=int, default=None, help="default: --epochs (see above)"
    )
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=5e-4, help="peak learning rate (cosine)")
    parser.add_argument(
        "--warmup-epochs", type=float, default=0.0, help="linear learning-rate warm-up (epochs)"
    )
    parser.add_argument(
        "--num-modes",
        type=int,
        default=6,
        help="K of every model; above 6 each is scored at K = 6 (its most probable modes) and at K",
    )
    parser.add_argument("--seeds", default="0", help="comma-separated, e.g. 0,1,2")
    parser.add_argument("--limit", type=int, default=None, help="first N training scenes")
    parser.add_argument("--val-limit", type=int, default=None)
    parser.add_argument("--lambda-fd", default=None, help="default: the backbone's preset")
    parser.add_argument("--lambda-od", default=None)
    parser.add_argument(
        "--no-mode-kd", action="store_true", help="output KD without the mode cross-entropy"
    )
    parser.add_argument(
        "--mode-matching",
        default="index",
        choices=MODE_MATCHINGS,
        help="output KD's mode pairing (index: the method; trajectory: nearest teacher "
        "mode; winner: each teacher sample with its nearest student mode)",
    )
    parser.add_argument(
        "--num-samples", type=int, default=1, help="teacher samples per mode and step"
    )
    parser.add_argument(
        "--init-from-teacher",
        action="store_true",
        help="students start from the teacher's shared weights (not the paper's method)",
    )
    parser.add_argument(
        "--model-kwargs", default="{}", help="backbone arguments as JSON, e.g. '{\"dropout\": 0}'"
    )
    parser.add_argument("--ablations", action="store_true")
    parser.add_argument(
        "--variants",
        default=None,
        help=f"comma-separated student variants instead, of: {', '.join(VARIANTS)}",
    )
    parser.add_argument(
        "--trained",
        action="append",
        default=[],
        metavar="RUN=FILE",
        help="teacher=FILE or mapless=FILE: that run's checkpoint or .safetensors export "
        "(the same settings) instead of training it; one seed only",
    )
    parser.add_argument("--live-teacher", action="store_true", help="no teacher cache")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--jobs", type=int, default=1, help="runs at once after the teacher (2 on a 2-core CPU)"
    )
    parser.add_argument("--workers", type=int, default=2, help="preprocessing workers")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument("--runs", type=Path, default=Path("runs/efficacy"))
    parser.add_argument("--tag", default=None, help="results file tag")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    variants = ablations_for(args.backbone) if args.ablations else None
    if args.variants:
        chosen = [v.strip() for v in args.variants.split(",") if v.strip()]
        unknown = [v for v in chosen if v not in VARIANTS]
        if unknown:
            parser.error(f"--variants: unknown {unknown}; choose from {list(VARIANTS)}")
        variants = {v: VARIANTS[v] for v in chosen}
    tag = args.tag or re.sub(
        r"[^A-Za-z0-9]+", "-", f"{args.backbone}_{args.data.split(':')[0]}"
    ).strip("-")
    tag += "" if args.num_modes == 6 else f"_K{args.num_modes}"  # its own folders and file
    options = {"cache_teacher": not args.live_teacher}
    for key in ("lambda_fd", "lambda_od"):
        if getattr(args, key) is not None:
            options[key] = getattr(args, key)
    if args.no_mode_kd:
        options["mode_kd"] = False
    if args.mode_matching != "index":
        options["mode_matching"] = args.mode_matching
    if args.num_samples != 1:
        options["num_samples"] = args.num_samples
    if args.init_from_teacher:
        options["init_from_teacher"] = True
    start = time.perf_counter()
    seeds = [int(s) for s in args.seeds.split(",") if s]
    trained = dict(item.partition("=")[::2] for item in args.trained)
    if any(name not in ("teacher", "mapless") or not f for name, f in trained.items()):
        parser.error(f"--trained: expected teacher=FILE or mapless=FILE, got {args.trained}")
    if trained and len(seeds) != 1:
        parser.error("--trained: with one seed only (the weights are one seed's)")
    bases = {
        seed: TrainConfig(
            backbone=args.backbone,
            data=args.data,
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            warmup_epochs=args.warmup_epochs,
            num_modes=args.num_modes,
            seed=seed,
            model_kwargs=json.loads(args.model_kwargs),
            device=args.device,
            limit=args.limit,
            cache_dir=args.cache_dir,
            preprocess_workers=args.workers,
            threads=args.threads,
            progress=not args.quiet,
        )
        for seed in seeds
    }
    roots = {seed: args.runs / tag / f"seed{seed}" for seed in seeds}
    if args.jobs > 1 and len(seeds) > 1:
        teachers = [teacher_config(bases[s], roots[s], args.teacher_epochs) for s in seeds]
        train_teachers(teachers, args.jobs, log=lambda text: print(f"[teachers] {text}"))
    per_seed = {}
    for seed in seeds:
        per_seed[seed] = compare(
            bases[seed],
            args.val_data,
            roots[seed],
            variants,
            options,
            args.val_limit,
            log=lambda text, s=seed: print(f"[seed {s}] {text}", flush=True),
            jobs=args.jobs,
            teacher_epochs=args.teacher_epochs,
            trained=trained,
        )
    config = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    RESULTS.mkdir(parents=True, exist_ok=True)
    # other distillation weights: the same run folder (teacher and mapless reused), its
    # own results file; the controls (self-distilled, no KD) join FOKD's file
    suffix = weights_tag(options) + teacher_tag(bases[seeds[0]], args.teacher_epochs)
    if args.ablations:
        suffix += "_ablations"
    elif variants is not None and not set(variants) <= set(MAIN_VARIANTS):
        suffix += "_" + re.sub(r"[^A-Za-z0-9]+", "-", "_".join(variants)).strip("-")
    out = RESULTS / f"distill_efficacy_{tag}{suffix}.json"
    merged = merge_per_seed(out, config, {str(k): v for k, v in per_seed.items()})
    table, spread, counts = seed_statistics(merged)
    teacher_epochs = args.teacher_epochs or args.epochs
    print(
        f"\n{args.backbone}: {args.data} -> {args.val_data}, {args.epochs} epochs "
        f"(teacher {teacher_epochs}), seeds {sorted(merged, key=int)} "
        f"(runs per name: {counts})"
    )
    print(format_metrics(table))
    if spread:
        print("standard deviation over the seeds:")
        print(format_metrics(spread))
    closed = {}
    for name in [n for n in table if n not in ("teacher", "mapless")]:
        same = seed_statistics({s: r for s, r in merged.items() if name in r})[0]
        closed[name] = gap_closed(same["teacher"], same["mapless"], same[name])
        shown = ", ".join(
            f"{k} {v * 100:.0f} %" if v is not None else f"{k} n/a" for k, v in closed[name].items()
        )
        print(f"gap closed by {name} (its seeds): {shown}")
    wall = time.perf_counter() - start
    result = {
        "config": config,
        "seeds": sorted(int(s) for s in merged),
        "runs_per_name": counts,
        "wall_seconds": wall,
        "mean": table,
        "std": spread,
        "gap_closed": closed,
        "per_seed": merged,
    }
    write_json(out, result)
    print(f"wrote {out} ({wall / 60:.1f} min)")


def seed_statistics(
    per_seed: dict[str, dict[str, Any]],
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]], dict[str, int]]:
    """Per run name: the mean and the standard deviation of each metric over the seeds
    that have the run (std only where two or more do), and how many seeds have it."""
    names = list(dict.fromkeys(n for runs in per_seed.values() for n in runs))
    mean, std, counts = {}, {}, {}
    for name in names:
        values = [runs[name]["metrics"] for runs in per_seed.values() if name in runs]
        counts[name] = len(values)
        mean[name] = {k: statistics.mean(v[k] for v in values) for k in values[0]}
        if len(values) > 1:
            std[name] = {k: statistics.stdev(v[k] for v in values) for k in values[0]}
    return mean, std, counts


if __name__ == "__main__":
    main()
