"""The three runs every example makes, one function per step, with the public API.

1. :func:`train_teacher`: a map-based backbone (``input="map"``);
2. :func:`train_mapless`: the same backbone without the map, the baseline;
3. :func:`distill_student`: a mapless student of the same backbone, trained with FOKD
   from the teacher's checkpoint;
4. :func:`print_table`: the three models on held-out scenes (focal agents, K = 6).

Each run starts afresh in its folder (``overwrite=True``: an example is rerun as a whole).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from torch_geometric.loader import DataLoader

from fokd_pyg.distill.run import DistillOptions, distill
from fokd_pyg.evaluate import evaluate, format_metrics
from fokd_pyg.training import TrainConfig, load_dataset, load_trained, train
from fokd_pyg.training.experiment import gap_closed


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
