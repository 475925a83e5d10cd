"""Teacher / mapless / FOKD comparison under one budget (the demo and the efficacy
benchmark run this)."""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from torch_geometric.loader import DataLoader

from fokd_pyg.distill.run import DistillOptions, distill
from fokd_pyg.evaluate import evaluate
from fokd_pyg.train import TrainConfig, load_dataset, load_trained, train

__all__ = ["ABLATIONS", "compare", "gap_closed"]

#: FOKD variants: name -> DistillOptions overrides.
ABLATIONS: dict[str, dict[str, Any]] = {
    "FOKD": {},
    "FOKD feature-only": {"output_kd": False},
    "FOKD output-only": {"feature_kd": False},
    "FOKD no-VR": {"variational": False},
    "FOKD no-decay": {"decay": False},
}


def gap_closed(
    teacher: dict[str, float], mapless: dict[str, float], student: dict[str, float]
) -> dict[str, float | None]:
    """Per metric ``(mapless - student) / (mapless - teacher)``; None where there is no gap."""
    out: dict[str, float | None] = {}
    for key in teacher:
        gap = mapless[key] - teacher[key]
        out[key] = (mapless[key] - student[key]) / gap if abs(gap) > 1e-12 else None
    return out


def compare(
    base: TrainConfig,
    val_data: str,
    root: Path,
    variants: dict[str, dict[str, Any]] | None = None,
    distill_options: dict[str, Any] | None = None,
    val_limit: int | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, dict[str, Any]]:
    """Train teacher, mapless baseline and FOKD variants with ``base``'s budget and seed,
    and evaluate each on ``val_data``.

    Returns:
        name -> ``{"seconds", "ckpt", "metrics"}`` (+ ``"gap_closed"`` for FOKD runs).
    """
    runs: dict[str, dict[str, Any]] = {}

    def run(name: str, fn: Callable[[str], object]) -> str:
        out = root / re.sub(r"\W+", "-", name.lower())
        start = time.perf_counter()
        fn(str(out))
        runs[name] = {"seconds": time.perf_counter() - start, "ckpt": str(out / "last.pt")}
        log(f"{name}: trained in {runs[name]['seconds']:.0f} s")
        return runs[name]["ckpt"]

    teacher = run("teacher", lambda out: train(replace(base, input="map", out=out)))
    run("mapless", lambda out: train(replace(base, input="mapless", out=out)))
    for name, flags in (variants if variants is not None else {"FOKD": {}}).items():
        options = DistillOptions(teacher=teacher, **{**(distill_options or {}), **flags})
        run(name, lambda out, o=options: distill(replace(base, out=out), o))
    val_config = TrainConfig(**{**asdict(base), "limit": None})
    val = load_dataset(val_data, val_config, val_limit, progress=base.progress)
    loader = DataLoader(val, batch_size=base.batch_size)
    for entry in runs.values():
        model, _ = load_trained(entry["ckpt"], base.device)
        entry["metrics"] = evaluate(model, loader, device=base.device)
    for name, entry in runs.items():
        if name not in ("teacher", "mapless"):
            entry["gap_closed"] = gap_closed(
                runs["teacher"]["metrics"], runs["mapless"]["metrics"], entry["metrics"]
            )
    return runs
