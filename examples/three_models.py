"""The three runs every example makes, one function per step, with the public API.

0. :func:`example_config`: the command line and the backbone's recipe for a few thousand
   optimiser steps (the paper's is one flag away: ``recipes["paper"]``);
1. :func:`train_teacher`: a map-based backbone (``input="map"``);
2. :func:`train_mapless`: the same backbone without the map, the baseline;
3. :func:`distill_student`: a mapless student of the same backbone, trained with FOKD
   from the teacher's checkpoint;
4. :func:`print_table`: the three models on held-out scenes (focal agents, K = 6).

Each run starts afresh in its folder (``overwrite=True``: an example is rerun as a whole).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from torch_geometric.loader import DataLoader

from fokd_pyg.distill.run import DistillOptions, distill
from fokd_pyg.evaluate import evaluate, format_metrics
from fokd_pyg.nn.registry import backbone_class
from fokd_pyg.training import TrainConfig, load_dataset, load_trained, train
from fokd_pyg.training.experiment import gap_closed


def example_config(
    backbone: str, doc: str, data: str, val_data: str, epochs: int
) -> tuple[argparse.Namespace, TrainConfig]:
    """Parse ``--data``, ``--val-data``, ``--epochs``, ``--device``, ``--out`` (defaults
    given here) and build the run's config with the backbone's default recipe."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--data", default=data)
    parser.add_argument("--val-data", default=val_data)
    parser.add_argument("--epochs", type=int, default=epochs)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--out", type=Path, default=Path(f"runs/example-{backbone}"))
    pairing = "output KD's mode pairing (default: the backbone's recipe)"
    parser.add_argument("--mode-matching", default=None, choices=["index", "winner"], help=pairing)
    args = parser.parse_args()
    recipe = backbone_class(backbone).recipes["default"]
    config = TrainConfig(
        backbone=backbone,
        data=args.data,
        epochs=args.epochs,
        lr=recipe.lr or 5e-4,
        warmup_epochs=recipe.warmup_epochs or 0.0,
        device=args.device,
        out=str(args.out),
    )
    return args, config


def distill_options(config: TrainConfig, teacher: Path, args: argparse.Namespace) -> DistillOptions:
    """FOKD with the backbone's recipe: its output-KD weight and options when it has them,
    else the paper's weights (which the teacher declares); the teacher's outputs cached
    (the teacher cache holds regression outputs, not a goal-based teacher's goals)."""
    cls = backbone_class(config.backbone)
    recipe = cls.recipes["default"]  # type: ignore[attr-defined]
    extra = dict(recipe.distill)
    if args.mode_matching is not None:
        extra["mode_matching"] = args.mode_matching
    cached = load_trained(teacher)[0].output_distribution != "goal_heatmap"
    return DistillOptions(
        teacher=str(teacher),
        cache_teacher=cached,
        lambda_fd=recipe.lambda_fd,
        lambda_od=recipe.lambda_od,
        **extra,
    )


def train_teacher(config: TrainConfig) -> Path:
    """Train the map-based teacher into ``config.out/teacher``; its checkpoint."""
    out = Path(config.out) / "teacher"
    train(replace(config, input="map", out=str(out)), overwrite=True)
    return out / "last.pt"


def train_mapless(config: TrainConfig) -> Path:
    """Train the mapless baseline with the same budget; its checkpoint."""
    out = Path(config.out) / "mapless"
    train(replace(config, input="mapless", out=str(out)), overwrite=True)
    return out / "last.pt"


def distill_student(config: TrainConfig, options: DistillOptions) -> Path:
    """Distil ``options.teacher`` into a mapless student (FOKD) with the same budget; its
    checkpoint."""
    out = Path(config.out) / "fokd"
    distill(replace(config, input="mapless", out=str(out)), options, overwrite=True)
    return out / "last.pt"


def print_table(checkpoints: dict[str, Path], config: TrainConfig, val_data: str) -> None:
    """Evaluate every checkpoint on ``val_data`` and print one row per model and the share
    of the teacher-mapless gap the student closes."""
    loader = DataLoader(load_dataset(val_data, config), batch_size=config.batch_size)
    rows = {}
    for name, ckpt in checkpoints.items():
        model, _ = load_trained(ckpt, config.device)
        rows[name] = evaluate(model, loader, device=config.device)
    print(format_metrics(rows))
    closed = gap_closed(rows["teacher"], rows["mapless"], rows["FOKD"])
    print("gap closed by FOKD: " + ", ".join(
        f"{k} {v:.0%}" if v is not None else f"{k} n/a (the teacher is not better)"
        for k, v in closed.items()
    ))  # fmt: skip
