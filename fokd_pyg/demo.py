"""``fokd demo``: the main job on the embedded default, the synthetic town.

No download: it generates a town, prints its statistics (the map matters: map oracle
vs. constant velocity; proxies cover part of the focal agents' futures), trains a small
map-based teacher, a mapless baseline and a FOKD student with the same budget and the
backbone's ``"default"`` recipe (learning rate, epochs and distillation settings,
:attr:`~fokd_pyg.nn.contract.Recipe`), prints their validation metrics and the share of
the gap FOKD closes, and draws the three models' predictions on one validation scene.
:func:`demo_settings` is that recipe, which ``benchmarks/demo_seeds.py`` runs on
several seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["demo_settings", "run_demo"]

#: Training scenes of the full and the quick demo; validation scenes are a fifth (>= 8).
SCENES, QUICK_SCENES = 1200, 24
#: Scenes whose statistics the demo prints (the first of the training town).
STATS_SCENES = 200


def _future_turn(scene: Any) -> float:
    """Heading change (radians) of the focal agent over its future: picks a scene to draw."""
    import numpy as np

    track = scene.positions[scene.focal, scene.historical_steps - 2 :]
    steps = np.diff(track, axis=0)
    if len(steps) < 2 or np.linalg.norm(steps, axis=1).sum() < 15.0:
        return 0.0  # slow agents: headings are noise
    angles = np.arctan2(steps[:, 1], steps[:, 0])
    return float(abs(np.angle(np.exp(1j * (angles[-1] - angles[0])))))


def demo_settings(
    scenes: int | None = None,
    seed: int = 0,
    quick: bool = False,
    epochs: int | None = None,
    backbone: str = "track-mlp",
    lr: float | None = None,
    threads: int | None = None,
    out: Path | None = None,
) -> tuple[Any, str, dict[str, Any]]:
    """The demo's comparison: ``(base TrainConfig, validation spec, distill options)``.

    Training data ``synthetic:scenes=N,seed=seed``, validation ``N // 5`` (at least 8)
    scenes of the town seeded ``seed + 1000`` (other road networks); learning rate,
    epochs and distillation settings from the backbone's ``"default"`` recipe where the
    arguments leave them None; the teacher is cached once for distillation. ``quick``:
    24 scenes, one epoch, batches of 8, no progress bars.
    """
    from fokd_pyg.training import TrainConfig
    from fokd_pyg.training.recipes import distill_values, train_values

    num = scenes if scenes is not None else (QUICK_SCENES if quick else SCENES)
    given = {k: v for k, v in {"lr": lr, "epochs": epochs}.items() if v is not None}
    values = train_values(backbone, "default", given)
    if quick and epochs is None:
        values["epochs"] = 1
    cache = out / "cache" if out is not None else Path(".cache/fokd")
    base = TrainConfig(
        backbone=backbone,
        data=f"synthetic:scenes={num},seed={seed}",
        batch_size=8 if quick else 32,
        seed=seed,
        cache_dir=str(cache),
        progress=not quick,
        threads=threads,
        **values,
    )
    val_spec = f"synthetic:scenes={max(8, num // 5)},seed={seed + 1000}"
    options = {**distill_values(backbone, "default", {}), "cache_teacher": True}
    return base, val_spec, options


def _describe(options: dict[str, Any]) -> str:
    """``"lambda_fd 0.1, lambda_od 0.1, winner mode matching"``: the FOKD settings."""
    parts = [f"lambda_fd {options['lambda_fd']}", f"lambda_od {options['lambda_od']}"]
    if options.get("mode_matching", "index") != "index":
        parts.append(f"{options['mode_matching']} mode matching")
    return ", ".join(parts)


def run_demo(
    out: Path,
    scenes: int | None = None,
    seed: int = 0,
    quick: bool = False,
    epochs: int | None = None,
    backbone: str = "track-mlp",
    lr: float | None = None,
    threads: int | None = None,
) -> dict[str, Any]:
    """Run the demo into folder ``out`` and return what it printed as a dict.

    Args:
        out: Folder for runs, caches and plots.
        scenes: Training scenes (default 1200; 24 with ``quick``).
        seed: Town and training seed.
        quick: A seconds-long smoke version (24 scenes, one epoch).
        epochs: Training epochs per model (None: the backbone's default recipe; 1 with
            ``quick``).
        backbone: Registered backbone. The default, TrackMLP, learns in minutes on a
            2-core CPU; HiVT needs far more optimiser steps than a few-minute budget
            gives (``fokd demo --backbone hivt-64 --epochs 30 --lr 5e-3`` for a longer
            run).
        lr: Peak learning rate (None: the backbone's default recipe).
        threads: torch CPU threads (None: torch's default).
    """
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.data.stats import format_stats, plural, scene_stats
    from fokd_pyg.evaluate import format_metrics
    from fokd_pyg.predict import focal_prediction
    from fokd_pyg.training import load_trained
    from fokd_pyg.training.experiment import compare

    out.mkdir(parents=True, exist_ok=True)
    base, val_spec, options = demo_settings(scenes, seed, quick, epochs, backbone, lr, threads, out)
    town = open_source(base.data)
    val_source = open_source(val_spec)
    num, num_val = len(town), len(val_source)
    print(
        f"== synthetic town: {plural(num, 'training scene')} (seed {seed}), "
        f"{plural(num_val, 'validation scene')} (seed {seed + 1000}: other road networks) =="
    )
    measured = min(num, STATS_SCENES)
    print(f"-- statistics of the first {plural(measured, 'training scene')} --")
    stats = scene_stats(town, limit=measured, progress=not quick)
    print(format_stats(stats))
    print(
        f"== training teacher, mapless baseline and FOKD student ({base.backbone}, "
        f"{plural(base.epochs, 'epoch')} each, lr {base.lr:g}; FOKD: {_describe(options)}) =="
    )
    runs = compare(base, val_spec, out / "runs", distill_options=options)
    table = {name: run["metrics"] for name, run in runs.items()}
    print(f"-- validation metrics on {plural(num_val, 'scene')} (lower is better) --")
    print(format_metrics(table))
    closed = runs["FOKD"]["gap_closed"]
    print("gap closed by FOKD: " + ", ".join(
        f"{k} {v * 100:.0f} %" if v is not None else f"{k} n/a" for k, v in closed.items()
    ))  # fmt: skip
    result: dict[str, Any] = {
        "stats": stats,
        "metrics": table,
        "gap_closed": closed,
        "scenes": {"train": num, "val": num_val, "stats": measured},
        "seconds": {name: run["seconds"] for name, run in runs.items()},
    }
    try:
        from fokd_pyg.viz import plot_predictions, plot_scene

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
