"""The ``fokd`` command: data, plots, training, evaluation, distillation, demo.

Run ``fokd --help`` or ``fokd COMMAND --help``. Every ``SOURCE`` is a spec of
:mod:`fokd_pyg.data.registry` (``synthetic``, ``av1-mini:val``, ``av2:DIR``, ...).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["build_parser", "main"]

Handler = Callable[[argparse.Namespace], int]


def _data_synth(args: argparse.Namespace) -> int:
    from fokd_pyg.data.scene_files import write_scenes
    from fokd_pyg.data.synthetic import SyntheticTown

    town = SyntheticTown(scenes=args.scenes, seed=args.seed, timing=args.timing)
    paths = write_scenes(town, args.out, progress=not args.quiet)
    print(f"wrote {len(paths)} scenes to {args.out}")
    return 0


def _data_stats(args: argparse.Namespace) -> int:
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.data.stats import format_stats, scene_stats

    source = open_source(args.source)
    stats = scene_stats(source, limit=args.limit, progress=not args.quiet)
    print(f"{source.name}: {len(source)} scenes")
    print(format_stats(stats))
    return 0


def _plot_scene(args: argparse.Namespace) -> int:
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.viz import plot_scene

    source = open_source(args.source)
    if not 0 <= args.index < len(source):
        raise SystemExit(f"--index {args.index} out of range: {source.name} has {len(source)}")
    out = plot_scene(source[args.index], args.out, extent=args.extent)
    print(f"wrote {out}")
    return 0


def _config_from_args(args: argparse.Namespace) -> Any:
    from fokd_pyg.training import TrainConfig

    return TrainConfig(
        backbone=args.backbone,
        input=getattr(args, "input", "mapless"),
        data=args.data,
        val_data=args.val_data,
        out=str(args.out),
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        weight_decay=args.weight_decay,
        num_modes=args.num_modes,
        seed=args.seed,
        device=args.device,
        limit=args.limit,
        val_limit=args.val_limit,
        cache_dir=str(args.cache_dir),
        preprocess_workers=args.preprocess_workers,
        threads=args.threads,
        progress=not args.quiet,
        model_kwargs=json.loads(args.model_kwargs),
        init_from=str(args.init_from) if getattr(args, "init_from", None) else None,
    )


def _train(args: argparse.Namespace) -> int:
    from fokd_pyg.training import train

    train(_config_from_args(args), resume=args.resume)
    return 0


def _distill(args: argparse.Namespace) -> int:
    from fokd_pyg.distill.run import DistillOptions, distill

    config = _config_from_args(args)
    config.input = "mapless"
    options = DistillOptions(
        teacher=str(args.teacher),
        taps=[t for t in args.taps.split(",") if t] if args.taps else None,
        lambda_fd=args.lambda_fd,
        lambda_od=args.lambda_od,
        decay=not args.no_decay,
        feature_kd=not args.no_feature_kd,
        output_kd=not args.no_output_kd,
        variational=not args.no_variational,
        cache_teacher=args.cache_teacher,
        num_samples=args.num_samples,
        tau=args.tau,
        mode_kd=not args.no_mode_kd,
        mode_matching=args.mode_matching,
        init_from_teacher=args.init_from_teacher,
        mapless_teacher=args.mapless_teacher,
    )
    distill(config, options, resume=args.resume)
    return 0


def _plot_predictions(args: argparse.Namespace) -> int:
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.predict import focal_prediction, run_name
    from fokd_pyg.training import load_trained
    from fokd_pyg.viz import plot_predictions

    source = open_source(args.source)
    scene = source[args.index]
    predictions = {}
    for ckpt in args.ckpt:
        model, config = load_trained(ckpt)
        name = run_name(config)
        while name in predictions:
            name += "'"
        predictions[name] = focal_prediction(model, scene, config)
    out = plot_predictions(scene, predictions, args.out, extent=args.extent)
    print(f"wrote {out}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from torch_geometric.loader import DataLoader

    from fokd_pyg.evaluate import evaluate, format_metrics
    from fokd_pyg.training import load_dataset, load_trained

    rows = {}
    for ckpt in args.ckpt:
        model, config = load_trained(ckpt, args.device)
        config.cache_dir = str(args.cache_dir)
        dataset = load_dataset(args.data, config, args.limit, progress=not args.quiet)
        loader = DataLoader(dataset, batch_size=args.batch_size)
        metrics = evaluate(model, loader, k=args.k, device=args.device, progress=not args.quiet)
        rows[f"{Path(ckpt).parent.name}/{Path(ckpt).name}"] = metrics
    print(format_metrics(rows))
    return 0


def _add_train_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backbone", default="hivt-64", help="hivt-64, hivt-128, ...")
    parser.add_argument("--data", default="synthetic", help="training data source spec")
    parser.add_argument("--val-data", default=None, help="validation source, per epoch")
    parser.add_argument("--out", required=True, type=Path, help="run folder")
    parser.add_argument("--epochs", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument(
        "--lr",
        type=float,
        default=5e-4,
        help="peak learning rate, cosine-annealed (HiVT's 5e-4 suits its ~400k steps; "
        "for a few thousand steps 5e-3 learns far faster, see the README)",
    )
    parser.add_argument("--weight-decay", type=float, default=1e-4)
    parser.add_argument("--num-modes", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--limit", type=int, default=None, help="first N training scenes")
    parser.add_argument("--val-limit", type=int, default=None)
    parser.add_argument("--cache-dir", type=Path, default=Path(".cache/fokd"))
    parser.add_argument("--preprocess-workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument(
        "--model-kwargs", default="{}", help="backbone arguments as JSON, e.g. '{\"dropout\": 0}'"
    )
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    parser.add_argument("--quiet", action="store_true")


def _add_train(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="train a backbone (map-based or mapless)")
    _add_train_args(train)
    train.add_argument("--input", choices=["map", "mapless"], default="map")
    train.add_argument(
        "--init-from",
        type=Path,
        default=None,
        help="start from this checkpoint's weights where name and shape agree",
    )
    train.set_defaults(func=_train)
    dst = sub.add_parser("distill", help="train a mapless student with a map-based teacher")
    _add_train_args(dst)
    dst.add_argument("--teacher", required=True, type=Path, help="teacher checkpoint")
    dst.add_argument(
        "--lambda-fd", default=None, help="schedule, e.g. 10,0.1@10 (default: the backbone's)"
    )
    dst.add_argument("--lambda-od", default=None, help="schedule, e.g. 1,0.1@10,0.01@20")
    dst.add_argument("--no-decay", action="store_true", help="constant weights")
    dst.add_argument("--no-feature-kd", action="store_true")
    dst.add_argument("--no-output-kd", action="store_true")
    dst.add_argument("--no-variational", action="store_true", help="plain L2 feature KD")
    dst.add_argument(
        "--no-mode-kd", action="store_true", help="output KD without the mode cross-entropy"
    )
    dst.add_argument("--tau", type=float, default=0.5, help="mode cross-entropy temperature")
    dst.add_argument(
        "--mode-matching",
        default="index",
        choices=("index", "trajectory", "winner"),  # fokd_pyg.distill.output.MODE_MATCHINGS
        help="output KD pairs mode i with teacher mode i (index, the method), with the "
        "nearest free teacher mode (trajectory), or each teacher sample with the nearest "
        "student mode (winner)",
    )
    dst.add_argument(
        "--taps",
        default=None,
        help="features to distil (default: the backbone's, HiVT: agent,map,fusion,global)",
    )
    dst.add_argument("--num-samples", type=int, default=1, help="teacher samples for KD")
    dst.add_argument("--cache-teacher", action="store_true", help="precompute the teacher")
    dst.add_argument(
        "--init-from-teacher",
        action="store_true",
        help="start the student from the teacher's weights where name and shape agree",
    )
    dst.add_argument(
        "--mapless-teacher",
        action="store_true",
        help="the teacher is a mapless model (the self-distillation control)",
    )
    dst.set_defaults(func=_distill)
    ev = sub.add_parser("eval", help="minADE/minFDE/MR/brier-minFDE of checkpoints")
    ev.add_argument("--ckpt", action="append", required=True, help="checkpoint (repeatable)")
    ev.add_argument("--data", required=True)
    ev.add_argument("--k", type=int, default=6)
    ev.add_argument("--batch-size", type=int, default=32)
    ev.add_argument("--limit", type=int, default=None)
    ev.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ev.add_argument("--cache-dir", type=Path, default=Path(".cache/fokd"))
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=_eval)


def _demo(args: argparse.Namespace) -> int:
    from fokd_pyg.demo import run_demo

    run_demo(
        Path(args.out),
        scenes=args.scenes,
        seed=args.seed,
        quick=args.quick,
        epochs=args.epochs,
        backbone=args.backbone,
        lr=args.lr,
    )
    return 0


def _add_data(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="make, inspect and describe scene data")
    dsub = data.add_subparsers(dest="data_command", required=True)
    synth = dsub.add_parser("synth", help="write synthetic-town scenes to a folder")
    synth.add_argument("--out", required=True, type=Path, help="output folder (*.npz)")
    synth.add_argument("--scenes", type=int, default=1000)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--timing", choices=["av1", "av2"], default="av1")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(func=_data_synth)
    stats = dsub.add_parser("stats", help="per-scene statistics and simple baselines")
    stats.add_argument("source", help="data source spec, e.g. synthetic or av1-mini:val")
    stats.add_argument("--limit", type=int, default=None, help="first N scenes only")
    stats.add_argument("--quiet", action="store_true")
    stats.set_defaults(func=_data_stats)


def _add_plot(sub: argparse._SubParsersAction) -> None:
    plot = sub.add_parser("plot", help="draw scenes and predictions (needs the viz extra)")
    psub = plot.add_subparsers(dest="plot_command", required=True)
    scene = psub.add_parser("scene", help="lanes, tracks, futures and proxies of one scene")
    scene.add_argument("source")
    scene.add_argument("--index", type=int, default=0)
    scene.add_argument("--out", required=True, type=Path)
    scene.add_argument("--extent", type=float, default=60.0, help="half-width in metres")
    scene.set_defaults(func=_plot_scene)
    pred = psub.add_parser("predictions", help="several models' predictions side by side")
    pred.add_argument("source")
    pred.add_argument("--ckpt", action="append", required=True, help="checkpoint (repeatable)")
    pred.add_argument("--index", type=int, default=0)
    pred.add_argument("--out", required=True, type=Path)
    pred.add_argument("--extent", type=float, default=50.0)
    pred.set_defaults(func=_plot_predictions)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fokd",
        description="Map-to-mapless knowledge distillation for trajectory prediction.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_data(sub)
    _add_plot(sub)
    _add_train(sub)
    demo = sub.add_parser("demo", help="the main job on the synthetic town (no download)")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--scenes", type=int, default=None, help="scenes in the demo town")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--epochs", type=int, default=None, help="epochs per model")
    demo.add_argument("--backbone", default="track-mlp", help="e.g. track-mlp, hivt-64")
    demo.add_argument("--lr", type=float, default=5e-4, help="peak learning rate")
    demo.add_argument("--quick", action="store_true", help="a tiny version for smoke tests")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    return func(args)


if __name__ == "__main__":
    sys.exit(main())
