"""VectorNet: a map-based teacher and a mapless student on the synthetic town.

Trains both variants of the ``vectornet`` backbone (``fokd_pyg.nn.vectornet``) for a few
epochs with the library's training loop and prints the focal-agent metrics of each on a
held-out synthetic town (a different seed).

    python examples/vectornet.py                              # a few minutes on a CPU
    python examples/vectornet.py --scenes 50 --val-scenes 20 --epochs 1   # smoke run
    python examples/vectornet.py --scenes 2000 --epochs 20 --device cuda
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torch_geometric.loader import DataLoader

from fokd_pyg.evaluate import evaluate, format_metrics
from fokd_pyg.training import TrainConfig, load_dataset, load_trained, train

#: Synthetic timing -> future steps (the town's ``timing`` option).
FUTURE_STEPS = {"av1": 30, "av2": 60}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=400, help="training scenes")
    parser.add_argument("--val-scenes", type=int, default=100, help="validation scenes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timing", choices=sorted(FUTURE_STEPS), default="av1")
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--embed-dim", type=int, default=64, help="VectorNet width (paper: 64)")
    parser.add_argument("--num-modes", type=int, default=6)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument("--out", type=Path, default=Path("runs/example-vectornet"))
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    args = parse_args(argv)
    town = f"timing={args.timing}"
    val_spec = f"synthetic:scenes={args.val_scenes},seed={args.seed + 1000},{town}"
    rows: dict[str, dict[str, float]] = {}
    for variant in ("map", "mapless"):
        config = TrainConfig(
            backbone="vectornet",
            input=variant,
            data=f"synthetic:scenes={args.scenes},seed={args.seed},{town}",
            out=str(args.out / variant),
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            num_modes=args.num_modes,
            seed=args.seed,
            device=args.device,
            cache_dir=args.cache_dir,
            threads=args.threads,
            progress=not args.no_progress,
            model_kwargs={
                "embed_dim": args.embed_dim,
                "future_steps": FUTURE_STEPS[args.timing],
            },
        )
        train(config)
        model, _ = load_trained(Path(config.out) / "last.pt", args.device)
        params = sum(p.numel() for p in model.parameters())
        val = load_dataset(val_spec, config, progress=config.progress)
        loader = DataLoader(val, batch_size=args.batch_size)
        name = f"vectornet-{args.embed_dim} {variant} ({params:,} params)"
        rows[name] = evaluate(model, loader, k=args.num_modes, device=args.device)
    print(format_metrics(rows))
    return rows


if __name__ == "__main__":
    main()
