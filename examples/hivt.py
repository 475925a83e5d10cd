"""HiVT-64: a map-based teacher, a mapless baseline and a FOKD student.

Small defaults that run in a few minutes on a 2-core CPU (the synthetic town, a few
epochs; too short for good numbers: the point is the steps). For a real run, train on
Argoverse 1 mini (``FOKD_DATA`` set to the folder holding ``argoverse1_mini/``):

    python examples/hivt.py
    python examples/hivt.py --data av1-mini:train --val-data av1-mini:val --epochs 16
"""

from __future__ import annotations

import argparse
from pathlib import Path

from three_models import distill_student, print_table, train_mapless, train_teacher

from fokd_pyg.distill.run import DistillOptions
from fokd_pyg.nn.registry import backbone_class
from fokd_pyg.training import TrainConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", default="hivt-64", help="hivt-64 or hivt-128")
    parser.add_argument("--data", default="synthetic:scenes=300")
    parser.add_argument("--val-data", default="synthetic:scenes=100,seed=1000")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--out", type=Path, default=Path("runs/example-hivt"))
    args = parser.parse_args()

    # The backbone's recipe for a few thousand optimiser steps (the paper's is one
    # flag away: recipes["paper"]).
    recipe = backbone_class(args.backbone).recipes["default"]
    config = TrainConfig(
        backbone=args.backbone,
        data=args.data,
        epochs=args.epochs,
        lr=recipe.lr or 5e-4,
        device=args.device,
        out=str(args.out),
    )
    # 1. the map-based teacher and 2. the mapless baseline, same budget
    teacher = train_teacher(config)
    mapless = train_mapless(config)
    # 3. the mapless student, distilled from the teacher with HiVT's paper weights
    #    (lambda_fd 10 -> 0.1 and lambda_od 1 -> 0.1 at epoch 10: the teacher declares them)
    student = distill_student(config, DistillOptions(teacher=str(teacher), cache_teacher=True))
    # 4. the three on held-out scenes
    print_table({"teacher": teacher, "mapless": mapless, "FOKD": student}, config, args.val_data)


if __name__ == "__main__":
    main()
