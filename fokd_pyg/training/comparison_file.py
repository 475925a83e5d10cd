"""A comparison's results file that gathers seeds and runs over several invocations.

``benchmarks/distill_efficacy.py`` trains, per seed, a teacher, a mapless model and
student variants, and writes ``{"config", "per_seed": {seed: {run: {"metrics", ...}}}}``.
Run folders need not outlive the machine they were trained on, so a later invocation
(another seed, or a control added to a seed, continued from shipped weights) merges its
runs into the file instead of replacing it: :func:`merge_per_seed` keeps the runs the file
has and the new invocation lacks, after checking that both describe the same comparison
(:data:`COMPARISON_KEYS`) and that a run present in both has the same metrics when it is
the teacher or the mapless model (the same network, evaluated again).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from fokd_pyg.training.errors import UserError

__all__ = ["COMPARISON_KEYS", "merge_per_seed", "read_comparison"]

#: Settings of ``distill_efficacy.py`` that make two invocations the same comparison.
COMPARISON_KEYS = (
    "backbone", "data", "val_data", "epochs", "teacher_epochs", "batch_size", "lr",
    "warmup_epochs", "limit", "val_limit", "lambda_fd", "lambda_od", "no_mode_kd",
    "mode_matching", "num_samples", "init_from_teacher", "model_kwargs",
)  # fmt: skip

#: Runs every seed shares with every student: re-evaluated, they must agree.
_SHARED_RUNS = ("teacher", "mapless")


def read_comparison(path: Path) -> dict[str, Any] | None:
    """The results file at ``path``, or None when there is none.

    Raises:
        UserError: when the file is not a comparison's JSON (naming it).
    """
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise UserError(f"results file {path}: not JSON ({err.msg}, line {err.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("per_seed"), dict):
        raise UserError(f"results file {path}: no per_seed table")
    return data


def merge_per_seed(
    path: Path, config: dict[str, Any], per_seed: dict[str, dict[str, Any]], tol: float = 1e-6
) -> dict[str, dict[str, Any]]:
    """``per_seed`` (seed -> run -> entry) with the runs of the results file at ``path``
    that it lacks: other seeds, and other runs of the same seeds.

    Args:
        path: the results file (absent: ``per_seed`` as it is).
        config: this invocation's settings (``COMPARISON_KEYS`` are compared).
        per_seed: this invocation's runs; they replace the file's runs of the same name.
        tol: largest difference of a shared run's metric between the file and now.

    Raises:
        UserError: when the file holds another comparison (naming the settings that
            differ) or a teacher / mapless run whose metrics differ from this one's.
    """
    old = read_comparison(path)
    if old is None:
        return per_seed
    before = old.get("config", {})
    differ = [k for k in COMPARISON_KEYS if before.get(k) != config.get(k)]
    if differ:
        shown = ", ".join(f"{k} {before.get(k)!r} there, {config.get(k)!r} now" for k in differ)
        raise UserError(
            f"results file {path} holds another comparison ({shown}); give another --tag"
        )
    merged: dict[str, dict[str, Any]] = {}
    for seed in sorted(set(old["per_seed"]) | set(per_seed), key=int):
        runs = dict(old["per_seed"].get(seed, {}))
        for name, entry in per_seed.get(seed, {}).items():
            if name in _SHARED_RUNS and name in runs:
                _check_same(runs[name]["metrics"], entry["metrics"], f"seed {seed} {name}", tol)
            runs[name] = entry
        merged[seed] = runs
    return merged


def _check_same(before: dict[str, float], now: dict[str, float], what: str, tol: float) -> None:
    for key, value in now.items():
        if key in before and not math.isclose(before[key], value, rel_tol=0.0, abs_tol=tol):
            raise UserError(
                f"{what}: {key} {value:.6f} now, {before[key]:.6f} in the results file: "
                "not the same network"
            )
