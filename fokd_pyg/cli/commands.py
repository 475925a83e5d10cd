"""The handlers of the ``fokd`` subcommands: ``args -> exit status``.

Each imports what it needs when it runs, so that ``fokd --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = [
    "data_stats",
    "data_synth",
    "demo_command",
    "distill_command",
    "eval_command",
    "export_command",
    "plot_predictions_command",
    "plot_scene_command",
    "predict_command",
    "train_command",
    "train_config",
]


def _user_error(text: str) -> Exception:
    from fokd_pyg.training.errors import UserError

    return UserError(text)


def data_synth(args: argparse.Namespace) -> int:
    from fokd_pyg.data.scene_files import write_scenes
    from fokd_pyg.data.synthetic import SyntheticTown

    town = SyntheticTown(scenes=args.scenes, seed=args.seed, timing=args.timing)
    paths = write_scenes(town, args.out, progress=not args.quiet)
    print(f"wrote {len(paths)} scenes to {args.out}")
    return 0


def data_stats(args: argparse.Namespace) -> int:
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.data.stats import format_stats, plural, scene_stats

    source = open_source(args.source)
    stats = scene_stats(source, limit=args.limit, progress=not args.quiet)
    read = len(source) if args.limit is None else min(args.limit, len(source))
    print(f"{source.name}: {plural(len(source), 'scene')}, statistics of the first {read}")
    print(format_stats(stats))
    return 0


def _scene_of(spec: str, index: int) -> Any:
    from fokd_pyg.data.registry import open_source

    source = open_source(spec)
    if not 0 <= index < len(source):
        raise _user_error(f"--index {index} out of range: {source.name} has {len(source)} scenes")
    return source[index]


def plot_scene_command(args: argparse.Namespace) -> int:
    from fokd_pyg.viz import plot_scene

    out = plot_scene(_scene_of(args.source, args.index), args.out, extent=args.extent)
    print(f"wrote {out}")
    return 0


def train_config(args: argparse.Namespace, **overrides: Any) -> Any:
    """The run's :class:`TrainConfig`: flags given, else ``overrides``, else the recipe's
    lr / epochs, else the command line's defaults, else the config's."""
    from fokd_pyg.nn.registry import check_backbone_name
    from fokd_pyg.training import TrainConfig
    from fokd_pyg.training.options import cli_defaults, given_values
    from fokd_pyg.training.recipes import train_values

    given = given_values(TrainConfig, args)
    values = {**cli_defaults(TrainConfig), **overrides, **given}
    backbone = values.get("backbone", TrainConfig.backbone)
    check_backbone_name(backbone)
    values.update(train_values(backbone, args.recipe, given))
    return TrainConfig(**values)


def train_command(args: argparse.Namespace) -> int:
    from fokd_pyg.training import check_config, train

    config = check_config(train_config(args))
    train(config, resume=args.resume, overwrite=args.overwrite)
    return 0


def distill_command(args: argparse.Namespace) -> int:
    from fokd_pyg.distill.run import DistillOptions, distill
    from fokd_pyg.training import trained_config
    from fokd_pyg.training.options import given_values
    from fokd_pyg.training.recipes import distill_values

    given = given_values(DistillOptions, args)
    teacher = trained_config(given["teacher"])
    # the student is the teacher's architecture on the teacher's data, unless told (a
    # backbone or number of modes other than the teacher's is refused by distill)
    taken = {"backbone": teacher.backbone, "num_modes": teacher.num_modes, "data": teacher.data}
    config = train_config(args, input="mapless", **taken)
    options = DistillOptions(**distill_values(config.backbone, args.recipe, given))
    distill(config, options, resume=args.resume, overwrite=args.overwrite)
    return 0


def plot_predictions_command(args: argparse.Namespace) -> int:
    from fokd_pyg.distill.goal_heatmap import GOAL_HEATMAP
    from fokd_pyg.nn.densetnt.heatmap import focal_goal_heatmap
    from fokd_pyg.predict import focal_prediction, run_name
    from fokd_pyg.training import load_trained
    from fokd_pyg.viz import check_plot_output, plot_predictions

    check_plot_output(args.out)  # before any checkpoint is read or prediction made
    scene = _scene_of(args.source, args.index)
    predictions, heatmaps = {}, {}
    for ckpt in args.ckpt:
        model, config = load_trained(ckpt)
        name = run_name(config)
        while name in predictions:
            name += "'"
        predictions[name] = focal_prediction(model, scene, config)
        if getattr(model, "output_distribution", None) == GOAL_HEATMAP:  # e.g. DenseTNT
            heatmaps[name] = focal_goal_heatmap(model, scene, config)
    out = plot_predictions(scene, predictions, args.out, extent=args.extent, heatmaps=heatmaps)
    print(f"wrote {out}")
    return 0


def eval_command(args: argparse.Namespace) -> int:
    from torch_geometric.loader import DataLoader

    from fokd_pyg.data.registry import check_source
    from fokd_pyg.evaluate import evaluate, format_metrics
    from fokd_pyg.nn.registry import reads_lane_edges
    from fokd_pyg.training import TrainConfig, load_dataset, load_trained, trained_config
    from fokd_pyg.training.options import cli_defaults, given_values
    from fokd_pyg.training.setup import check_timing, open_scenes

    settings = {**cli_defaults(TrainConfig), **given_values(TrainConfig, args)}
    batch_size = settings.get("batch_size", TrainConfig.batch_size)
    device = settings.get("device", TrainConfig.device)
    progress = settings.get("progress", True)
    configs = {ckpt: trained_config(ckpt) for ckpt in args.ckpt}  # every file read first
    needs_lanes = any(c.input == "map" for c in configs.values())
    check_source(args.data, needs_lanes=needs_lanes, label="--data")
    lane_edges = any(reads_lane_edges(c.backbone) for c in configs.values())
    source = open_scenes(args.data, "--data", lane_edges=lane_edges)
    _check_goal_objective(args.goal_objective)
    models = {ckpt: load_trained(ckpt, device) for ckpt in args.ckpt}
    for ckpt, (model, _) in models.items():  # a timing mismatch fails before any graph
        check_timing(model, source, ckpt, args.data)
    goal_based = _set_goal_objective(models, args.goal_objective)
    rows = {}
    for ckpt, (model, config) in models.items():
        config.cache_dir = settings.get("cache_dir", TrainConfig.cache_dir)
        dataset = load_dataset(source, config, settings.get("limit"), progress, label="--data")
        loader = DataLoader(dataset, batch_size=batch_size)
        metrics = evaluate(
            model, loader, k=args.k, device=device, progress=progress, agents=args.agents
        )
        name = f"{Path(ckpt).parent.name}/{Path(ckpt).name}"
        if ckpt in goal_based:
            name += f" ({model.objective} goals)"
        rows[name] = metrics
    print(json.dumps(rows, indent=1) if args.json else format_metrics(rows))
    return 0


def _check_goal_objective(objective: str | None) -> None:
    """Refuse a ``--goal-objective`` that is not one of the goal-set objectives."""
    from fokd_pyg.nn.densetnt.model import OBJECTIVES

    if objective is not None and objective not in OBJECTIVES:
        raise _user_error(
            f"--goal-objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}"
        )


def _set_goal_objective(models: dict[str, Any], objective: str | None) -> set[str]:
    """Make the goal-based models (those with ``set_objective``: DenseTNT teachers) choose
    their goals by ``objective``; the checkpoints that are goal-based. A given objective
    with no goal-based checkpoint is an error."""
    goal_based = {c for c, (m, _) in models.items() if hasattr(m, "set_objective")}
    if objective is None:
        return goal_based
    if not goal_based:
        raise _user_error(
            "--goal-objective chooses the goals of a goal-based teacher (densetnt --input "
            "map), and no --ckpt is one"
        )
    for ckpt in goal_based:
        models[ckpt][0].set_objective(objective)
    return goal_based


def export_command(args: argparse.Namespace) -> int:
    from fokd_pyg.training.export import export_trained

    out, sha256 = export_trained(args.ckpt, args.out)
    print(f"wrote {out} (sha256 {sha256})")
    return 0


def predict_command(args: argparse.Namespace) -> int:
    from fokd_pyg.data.argoverse2 import Argoverse2
    from fokd_pyg.data.av2_submission import write_submission
    from fokd_pyg.training import load_trained
    from fokd_pyg.training.setup import check_timing, open_scenes

    if Path(args.out).suffix != ".parquet":
        raise _user_error(f"predict: --out {args.out} must end in .parquet")
    source = open_scenes(args.data, "--data")
    if not isinstance(source, Argoverse2):
        raise _user_error(f"predict: --data {args.data!r} is not an Argoverse 2 source (av2:DIR)")
    model, config = load_trained(args.ckpt)
    check_timing(model, source, args.ckpt, args.data)
    out = write_submission(model, source, config, args.out, progress=not args.quiet)
    print(f"wrote {out} ({len(source)} scenarios)")
    return 0


def demo_command(args: argparse.Namespace) -> int:
    from fokd_pyg.demo import run_demo

    run_demo(
        Path(args.out),
        scenes=args.scenes,
        seed=args.seed,
        quick=args.quick,
        epochs=args.epochs,
        backbone=args.backbone,
        lr=args.lr,
        threads=args.threads,
    )
    return 0
