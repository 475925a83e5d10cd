"""Tests for fokd_pyg/demo.py: the quick demo runs the whole main job."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fokd_pyg.demo import demo_settings, run_demo
from fokd_pyg.nn.track_mlp import TrackMLP


def test_quick_demo_trains_three_models_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    result = run_demo(tmp_path, quick=True)
    printed = capsys.readouterr().out
    stats = result["stats"]
    assert stats["oracle_minFDE_1"] < stats["cv_minFDE_1"]
    assert set(result["metrics"]) == {"teacher", "mapless", "FOKD"}
    for metrics in result["metrics"].values():
        assert all(value >= 0.0 for value in metrics.values())
        assert metrics["brier-minFDE_6"] >= metrics["minFDE_6"]
        assert 0.0 <= metrics["MR_6"] <= 1.0
    assert set(result["gap_closed"]) == set(result["metrics"]["FOKD"])
    for plot in result["plots"]:
        assert Path(plot).read_bytes()[:4] == b"\x89PNG"
    # the header, the statistics table and the metrics table agree on the counts
    assert result["scenes"] == {"train": 24, "val": 8, "stats": 24}
    assert "24 training scenes (seed 0), 8 validation scenes (seed 1000" in printed
    assert "statistics of the first 24 training scenes" in printed
    assert re.search(r"^scenes\s+24\s", printed, re.MULTILINE)
    assert "validation metrics on 8 scenes" in printed
    assert "1 epoch each" in printed and "1 epochs" not in printed
    assert "\n\n" not in printed  # no blank lines
    assert "lambda_fd" in printed  # the FOKD settings are shown


def test_demo_settings_follow_the_default_recipe(tmp_path: Path) -> None:
    recipe = TrackMLP.recipes["default"]
    base, val_spec, options = demo_settings(seed=3, out=tmp_path)
    assert base.data == "synthetic:scenes=1200,seed=3"
    assert val_spec == "synthetic:scenes=240,seed=1003"
    assert (base.lr, base.epochs, base.batch_size) == (recipe.lr, recipe.epochs, 32)
    assert options["lambda_fd"] == recipe.lambda_fd and options["lambda_od"] == recipe.lambda_od
    assert options["cache_teacher"] is True
    for key, value in recipe.distill.items():
        assert options[key] == value
    # arguments win over the recipe; quick is one short epoch
    base, _, _ = demo_settings(scenes=50, lr=1e-3, epochs=2, out=tmp_path)
    assert (base.lr, base.epochs, base.data) == (1e-3, 2, "synthetic:scenes=50,seed=0")
    base, val_spec, _ = demo_settings(quick=True, out=tmp_path)
    assert (base.epochs, base.batch_size, base.progress) == (1, 8, False)
    assert val_spec == "synthetic:scenes=8,seed=1000"
