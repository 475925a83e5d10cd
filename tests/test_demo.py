"""Tests for fokd_pyg/demo.py: the quick demo runs the whole main job."""

from __future__ import annotations

from pathlib import Path

from fokd_pyg.demo import run_demo


def test_quick_demo_trains_three_models_and_plots(tmp_path: Path) -> None:
    result = run_demo(tmp_path, quick=True)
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
