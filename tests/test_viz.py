"""Tests for fokd_pyg/viz.py: plots write images with a legend, and the per-panel errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.registry import open_source
from fokd_pyg.viz import focal_errors, plot_predictions, plot_scene

pytest.importorskip("matplotlib")


def _scene():
    return open_source("synthetic:scenes=2,seed=5")[1]


def test_focal_errors_by_hand() -> None:
    scene = _scene()
    truth = scene.positions[scene.focal, scene.historical_steps :].astype(np.float64)
    valid = scene.valid[scene.focal, scene.historical_steps :]
    last = int(np.flatnonzero(valid)[-1])
    shifted = truth + np.array([3.0, 4.0])  # 5 m off at every step
    exact = truth.copy()
    exact[last] += np.array([0.0, 1.0])  # 1 m off at the end only
    ade, fde = focal_errors(scene, np.stack([shifted, exact]))
    assert fde == pytest.approx(1.0) and ade == pytest.approx(1.0 / valid.sum())


def test_plots_write_images_with_legends(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    scene = _scene()
    truth = scene.positions[scene.focal, scene.historical_steps :]
    modes = truth[None] + np.linspace(-2, 2, 6)[:, None, None]
    prob = np.full(6, 1 / 6)
    made: list = []
    real_save = plt.Figure.savefig

    def keep(fig, *args, **kwargs):  # noqa: ANN001, ANN202
        made.append([t.get_text() for leg in fig.legends for t in leg.get_texts()])
        made[-1] += [t.get_text() for ax in fig.axes if ax.get_legend() for t in
                     ax.get_legend().get_texts()]  # fmt: skip
        made[-1] += [ax.get_title() for ax in fig.axes]
        return real_save(fig, *args, **kwargs)

    plt.Figure.savefig = keep  # type: ignore[method-assign]
    try:
        assert plot_scene(scene, tmp_path / "scene.png").stat().st_size > 0
        out = plot_predictions(scene, {"teacher": (modes, prob), "FOKD": (modes, prob)},
                               tmp_path / "pred.svg")  # fmt: skip
    finally:
        plt.Figure.savefig = real_save  # type: ignore[method-assign]
    assert out.read_text().lstrip().startswith("<?xml")  # the format follows the suffix
    scene_texts, pred_texts = made
    assert {"lane: left turn", "focal agent", "agent proxies (mapless input)"} <= set(scene_texts)
    assert {"ground truth", "predicted modes", "agent proxies (mapless input)"} <= set(pred_texts)
    assert any(t.startswith("FOKD\nminADE") for t in pred_texts)
    with pytest.raises(ValueError, match="is a folder"):
        plot_scene(scene, tmp_path)


def test_a_goal_heat_map_is_drawn_under_the_modes_of_its_panel(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from fokd_pyg.viz import HEATMAP_LABEL

    scene = _scene()
    truth = scene.positions[scene.focal, scene.historical_steps :]
    modes = truth[None] + np.linspace(-2, 2, 6)[:, None, None]
    prob = np.full(6, 1 / 6)
    goals = truth[-1] + np.stack(np.meshgrid(np.arange(-5, 5), np.arange(-5, 5)), -1).reshape(-1, 2)
    heat = np.full(100, 1e-6)
    heat[:40] = 1.0  # 40 drawn, 60 below the 1e-3 floor
    layers: list = []
    real_save = plt.Figure.savefig

    def keep(fig, *args, **kwargs):  # noqa: ANN001, ANN202
        layers.extend(
            (ax.get_title().split("\n")[0], c)
            for ax in fig.axes
            for c in ax.collections
            if c.get_gid() == HEATMAP_LABEL
        )
        layers.append([t.get_text() for leg in fig.legends for t in leg.get_texts()])
        return real_save(fig, *args, **kwargs)

    plt.Figure.savefig = keep  # type: ignore[method-assign]
    try:
        out = plot_predictions(
            scene,
            {"teacher": (modes, prob), "FOKD": (modes, prob)},
            tmp_path / "heat.png",
            heatmaps={"teacher": (goals, heat / heat.sum())},
        )
    finally:
        plt.Figure.savefig = real_save  # type: ignore[method-assign]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    *drawn, legend = layers
    assert [name for name, _ in drawn] == ["teacher"]  # the teacher's panel only
    layer = drawn[0][1]
    assert len(layer.get_offsets()) == 40 and layer.get_zorder() < 6  # under the modes
    assert f"{HEATMAP_LABEL} (goals)" in legend
    with pytest.raises(ValueError, match=r"heat maps of \['student'\] have no predictions"):
        plot_predictions(scene, {"teacher": (modes, prob)}, tmp_path / "x.png",
                         heatmaps={"student": (goals, heat)})  # fmt: skip
    assert not (tmp_path / "x.png").exists()
