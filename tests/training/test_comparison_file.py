"""Tests for fokd_pyg/training/comparison_file.py: seeds and runs of several invocations
gathered in one results file, refused when they are not the same comparison."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from fokd_pyg.training.comparison_file import COMPARISON_KEYS, merge_per_seed, read_comparison
from fokd_pyg.training.errors import UserError

CONFIG = {"backbone": "hivt-64", "data": "av1-mini:train", "epochs": 16, "lr": 5e-3, "jobs": 2}


def _run(minfde: float) -> dict[str, Any]:
    return {"metrics": {"minFDE_6": minfde, "MR_6": minfde / 10}, "seconds": 1.0}


def _write(path: Path, per_seed: dict[str, Any], config: dict[str, Any] = CONFIG) -> Path:
    path.write_text(json.dumps({"config": config, "per_seed": per_seed}))
    return path


def test_without_a_file_the_runs_are_kept_as_they_are(tmp_path: Path) -> None:
    runs = {"0": {"teacher": _run(3.0)}}
    assert merge_per_seed(tmp_path / "none.json", CONFIG, runs) == runs
    assert read_comparison(tmp_path / "none.json") is None


def test_other_seeds_and_other_runs_of_a_seed_are_kept(tmp_path: Path) -> None:
    old = {
        "0": {"teacher": _run(3.0), "mapless": _run(4.0), "FOKD": _run(3.2)},
        "1": {"teacher": _run(3.1), "mapless": _run(4.1), "FOKD": _run(3.3)},
    }
    path = _write(tmp_path / "r.json", old)
    new = {
        "0": {"teacher": _run(3.0), "mapless": _run(4.0), "self-distilled": _run(3.6)},
        "2": {"teacher": _run(2.9), "mapless": _run(4.2), "FOKD": _run(3.1)},
    }
    # settings that do not define the comparison (jobs, threads) may differ
    merged = merge_per_seed(path, {**CONFIG, "jobs": 1}, new)
    assert list(merged) == ["0", "1", "2"]
    assert set(merged["0"]) == {"teacher", "mapless", "FOKD", "self-distilled"}
    assert merged["1"] == old["1"] and merged["2"] == new["2"]
    # a student trained again replaces the file's
    again = merge_per_seed(path, CONFIG, {"0": {"FOKD": _run(3.25)}})
    assert again["0"]["FOKD"] == _run(3.25)


def test_another_comparison_is_refused_naming_the_settings(tmp_path: Path) -> None:
    assert "warmup_epochs" in COMPARISON_KEYS and "jobs" not in COMPARISON_KEYS
    path = _write(tmp_path / "r.json", {"0": {"teacher": _run(3.0)}})
    with pytest.raises(UserError, match=r"r\.json holds another comparison \(lr 0\.005 there"):
        merge_per_seed(path, {**CONFIG, "lr": 2e-3}, {"1": {"teacher": _run(3.0)}})


def test_a_shared_run_evaluated_again_must_agree(tmp_path: Path) -> None:
    path = _write(tmp_path / "r.json", {"0": {"teacher": _run(3.0), "FOKD": _run(3.2)}})
    with pytest.raises(UserError, match="seed 0 teacher: minFDE_6 3.100000 now, 3.000000"):
        merge_per_seed(path, CONFIG, {"0": {"teacher": _run(3.1)}})
    # within the tolerance it is the same network
    merged = merge_per_seed(path, CONFIG, {"0": {"teacher": _run(3.0 + 1e-9)}})
    assert merged["0"]["FOKD"] == _run(3.2)


@pytest.mark.parametrize(("text", "match"), [("{", "not JSON"), ("[]", "no per_seed table")])
def test_a_file_that_is_not_a_comparison_is_refused(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "r.json"
    path.write_text(text)
    with pytest.raises(UserError, match=f"results file {path}: {match}"):
        merge_per_seed(path, CONFIG, {})
