"""VectorNet: a map-based teacher, a mapless baseline and a FOKD student.

Small defaults that run in a few minutes on a 2-core CPU (the synthetic town). The
student uses the library's recommended VectorNet distillation (each teacher sample
trains its nearest student mode, ``mode_matching="winner"``; the paper's index pairing
is ``--mode-matching index``). On Argoverse 1 mini (``FOKD_DATA`` set):

    python examples/vectornet.py
    python examples/vectornet.py --data av1-mini:train --val-data av1-mini:val --epochs 16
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
    parser.add_argument("--data", default="synthetic:scenes=600")
    parser.add_argument("--val-data", default="synthetic:scenes=150,seed=1000")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--mode-matching", default="winner", choices=["index", "winner"])
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--out", type=Path, default=Path("runs/example-vectornet"))
    args = parser.parse_args()

    recipe = backbone_class("vectornet").recipes["default"]
    config = TrainConfig(
        backbone="vectornet",
        data=args.data,
        epochs=args.epochs,
        lr=recipe.lr or 5e-4,
        device=args.device,
        out=str(args.out),
    )
    # 1. the map-based teacher and 2. the mapless baseline, same budget
    teacher = train_teacher(config)
    mapless = train_mapless(config)
    # 3. the mapless student: the recipe's output-KD weight and teacher samples
    options = DistillOptions(
        teacher=str(teacher),
        cache_teacher=True,
        lambda_od=recipe.lambda_od,
        mode_matching=args.mode_matching,
        num_samples=int(recipe.distill.get("num_samples", 1)),
    )
    student = distill_student(config, options)
    # 4. the three on held-out scenes
    print_table({"teacher": teacher, "mapless": mapless, "FOKD": student}, config, args.val_data)


if __name__ == "__main__":
    main()
