"""HiVT-64: a map-based teacher, a mapless baseline and a FOKD student, in minutes.

The small version of the real run: by default it trains each model for a few epochs on
the first scenes of Argoverse 1 mini train (when ../shared/data is there; the synthetic
town otherwise) and evaluates on Argoverse 1 mini val.

    python examples/hivt.py                       # ~10 minutes on a 2-core CPU
    python examples/hivt.py --data synthetic:scenes=600 --val-data synthetic:scenes=150,seed=9
    python examples/hivt.py --backbone hivt-128 --limit 2000 --epochs 6 --device cuda
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fokd_pyg.data.source import data_root
from fokd_pyg.evaluate import format_metrics
from fokd_pyg.training import TrainConfig
from fokd_pyg.training.experiment import compare


def main() -> None:
    real = data_root() is not None
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", default="hivt-64")
    parser.add_argument("--data", default="av1-mini:train" if real else "synthetic:scenes=600")
    parser.add_argument(
        "--val-data", default="av1-mini:val" if real else "synthetic:scenes=150,seed=1000"
    )
    parser.add_argument("--limit", type=int, default=600, help="first N training scenes")
    parser.add_argument("--val-limit", type=int, default=300)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument(
        "--lr",
        type=float,
        default=5e-3,
        help="peak learning rate; the paper's 5e-4 is for ~400k steps, a few hundred need more",
    )
    parser.add_argument("--jobs", type=int, default=2, help="students trained at once")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--out", type=Path, default=Path("runs/example-hivt"))
    args = parser.parse_args()
    base = TrainConfig(
        backbone=args.backbone,
        data=args.data,
        epochs=args.epochs,
        limit=args.limit,
        lr=args.lr,
        device=args.device,
        preprocess_workers=2,
    )
    runs = compare(base, args.val_data, args.out, val_limit=args.val_limit, jobs=args.jobs)
    print(format_metrics({name: run["metrics"] for name, run in runs.items()}))
    for name, run in runs.items():
        print(f"{name}: {run['seconds']:.0f} s, checkpoint {run['ckpt']}")


if __name__ == "__main__":
    main()
