"""``fokd demo``: the main job on the embedded default, the synthetic town.

No download: it generates a town, prints its statistics (the map matters: map-aware
oracle vs. constant velocity; proxies cover the focal agents' future lanes), trains a
small map-based teacher, a mapless baseline and a FOKD student with the same budget,
prints their metrics and the share of the gap FOKD closes, and draws the three models'
predictions on one validation scene.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["run_demo"]


def _future_turn(scene: Any) -> float:
    """Heading change (radians) of the focal agent over its future: picks a scene to draw."""
    import numpy as np

    track = scene.positions[scene.focal, scene.num_obs - 2 :]
    steps = np.diff(track, axis=0)
    if len(steps) < 2 or np.linalg.norm(steps, axis=1).sum() < 15.0:
        return 0.0  # slow agents: headings are noise
    angles = np.arctan2(steps[:, 1], steps[:, 0])
    return float(abs(np.angle(np.exp(1j * (angles[-1] - angles[0])))))


def run_demo(
    out: Path,
    scenes: int | None = None,
    seed: int = 0,
    quick: bool = False,
    epochs: int | None = None,
    backbone: str = "track-mlp",
    lr: float = 5e-4,
    threads: int | None = None,
) -> dict[str, Any]:
    """Run the demo into folder ``out`` and return what it printed as a dict.

    Args:
        out: Folder for runs, caches and plots.
        scenes: Training scenes (default 600; 24 with ``quick``).
        seed: Town and training seed.
        quick: A seconds-long smoke version (24 scenes, one epoch).
        epochs: Training epochs per model (default 10; 1 with ``quick``).
        backbone: Registered backbone. The default, TrackMLP, learns in minutes on a
            2-core CPU; HiVT needs far more optimiser steps than a few-minute budget
            gives (``fokd demo --backbone hivt-64 --epochs 30 --lr 5e-3`` for a longer
            run).
        lr: Peak learning rate. With 5e-3 TrackMLP learns far more in the same steps
            (minFDE_6 2.4-2.9 instead of 4.3-4.6), but then its mapless baseline beats its
            teacher: its mean-pooled map branch is too weak a use of the map to teach.
        threads: torch CPU threads (None: torch's default).
    """
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.data.stats import format_stats, scene_stats
    from fokd_pyg.evaluate import format_metrics
    from fokd_pyg.predict import focal_prediction
    from fokd_pyg.training import TrainConfig, load_trained
    from fokd_pyg.training.experiment import compare

    out.mkdir(parents=True, exist_ok=True)
    num = scenes if scenes is not None else (24 if quick else 600)
    num_val = max(8, num // 5)
    train_spec = f"synthetic:scenes={num},seed={seed}"
    val_spec = f"synthetic:scenes={num_val},seed={seed + 1000}"
    town = open_source(train_spec)
    print(f"== synthetic town: {num} training scenes, {num_val} validation scenes ==")
    stats = scene_stats(town, limit=min(num, 200), progress=not quick)
    print(format_stats(stats))

    base = TrainConfig(
        backbone=backbone,
        data=train_spec,
        epochs=epochs if epochs is not None else (1 if quick else 10),
        batch_size=8 if quick else 32,
        lr=lr,
        seed=seed,
        cache_dir=str(out / "cache"),
        progress=not quick,
        threads=threads,
    )
    print(f"== training teacher, mapless baseline and FOKD student ({base.backbone}, "
          f"{base.epochs} epochs each) ==")  # fmt: skip
    runs = compare(base, val_spec, out / "runs")
    table = {name: run["metrics"] for name, run in runs.items()}
    print(format_metrics(table))
    closed = runs["FOKD"]["gap_closed"]
    print("gap closed by FOKD: " + ", ".join(
        f"{k} {v * 100:.0f} %" if v is not None else f"{k} n/a" for k, v in closed.items()
    ))  # fmt: skip
    result: dict[str, Any] = {"stats": stats, "metrics": table, "gap_closed": closed}
    try:
        from fokd_pyg.viz import plot_predictions, plot_scene

        val_source = open_source(val_spec)
        val_scene = max((val_source[i] for i in range(min(20, len(val_source)))), key=_future_turn)
        predictions = {}
        for name, run in runs.items():
            model, config = load_trained(run["ckpt"])
            predictions[name] = focal_prediction(model, val_scene, config)
        result["plots"] = [
            str(plot_scene(town[0], out / "scene.png")),
            str(plot_predictions(val_scene, predictions, out / "predictions.png")),
        ]
        print("wrote " + ", ".join(result["plots"]))
    except ImportError as exc:
        print(f"(no plots: {exc})")
    return result
