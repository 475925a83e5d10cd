"""Scene statistics: errors, turning, proxy coverage, the table, Argoverse 1 mini."""

from __future__ import annotations

import numpy as np
import pytest

from fokd_pyg.data.source import data_root
from fokd_pyg.data.stats import (
    STAT_HELP,
    format_stats,
    has_lane_graph,
    plural,
    proxy_coverage,
    scene_stats,
    trajectory_errors,
    turns,
)
from fokd_pyg.scene import Scene


def _scene(tracks: list[np.ndarray], valid: np.ndarray | None = None, **lanes) -> Scene:
    pos = np.stack(tracks).astype(np.float64)
    return Scene(
        scene_id="hand",
        positions=pos,
        valid=np.ones(pos.shape[:2], bool) if valid is None else valid,
        agent_type=np.zeros(len(tracks), np.int64),
        focal=0,
        historical_steps=20,
        **lanes,
    ).validate()


def _line(start: tuple[float, float], step: tuple[float, float], n: int = 50) -> np.ndarray:
    return np.asarray(start) + np.arange(n)[:, None] * np.asarray(step)


def test_trajectory_errors_hand_computed() -> None:
    scene = _scene([_line((0, 0), (1, 0))])
    pred = scene.positions[0, 20:] + np.array([3.0, 4.0])  # 5 m off everywhere
    pred[-1] += np.array([0.0, 5.0])  # the endpoint 10 m off (3, 9) -> sqrt(90)
    ade, fde = trajectory_errors(pred, scene)
    assert fde == pytest.approx(np.sqrt(90.0))
    assert ade == pytest.approx((29 * 5.0 + np.sqrt(90.0)) / 30)
    scene.valid[0, 45:] = False  # FDE moves to the last valid step
    assert trajectory_errors(pred, scene)[1] == pytest.approx(5.0)


def test_turns() -> None:
    straight = _line((0, 0), (1, 0))
    assert not turns(_scene([straight]))
    angle = np.concatenate([np.zeros(20), np.linspace(0, np.pi / 2, 30)])
    turning = np.cumsum(np.stack([np.cos(angle), np.sin(angle)], 1), axis=0)
    assert turns(_scene([turning]))
    assert not turns(_scene([np.zeros((50, 2))]))  # standing still is no turn


def test_proxy_coverage_hand_built() -> None:
    focal = _line((0, 0), (1, 0))  # the future covers x = 20..49
    ahead = _line((30, 0.5), (1, 0))  # observed from x = 30 to 49, same direction
    assert proxy_coverage(_scene([focal, ahead])) == pytest.approx(21 / 30)  # x = 29..49
    oncoming = _line((49, 0.5), (-1, 0))
    assert proxy_coverage(_scene([focal, oncoming])) == 0.0
    beside = _line((30, 5.0), (1, 0))
    assert proxy_coverage(_scene([focal, beside])) == 0.0
    # Only observed displacements count: the same agent seen in the future only.
    valid = np.ones((2, 50), bool)
    valid[1, :20] = False
    assert proxy_coverage(_scene([focal, ahead], valid)) == 0.0


class _ListSource:
    name = "hand"

    def __init__(self, scenes: list[Scene]) -> None:
        self.scenes = scenes

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, i: int) -> Scene:
        return self.scenes[i]

    def cache_key(self) -> dict:
        return {}


def test_scene_stats_without_a_lane_graph() -> None:
    a = _scene([_line((0, 0), (1, 0)), _line((0, 5), (1, 0))])
    curve = np.concatenate([np.zeros(25), np.linspace(0, 1.2, 25)])
    b = _scene([np.cumsum(np.stack([np.cos(curve), np.sin(curve)], 1), axis=0)] * 3)
    stats = scene_stats(_ListSource([a, b, a]), limit=2, progress=False)
    assert stats["scenes"] == 2
    assert stats["agents_mean"] == pytest.approx(2.5)
    assert stats["turning_share"] == pytest.approx(0.5)
    assert stats["cv_minFDE_1"] > 0 and stats["cv_MR_1"] == pytest.approx(0.5)
    assert stats["oracle_minFDE_1"] is None and stats["oracle_cv_fde_ratio"] is None
    table = format_stats(stats, explain=False)
    assert "agents_mean" in table and "oracle_minFDE_1" in table
    assert table.splitlines()[0].split() == ["source", "hand"]
    row = next(line for line in table.splitlines() if line.startswith("oracle_minFDE_1"))
    assert row.split()[-1] == "-"
    # with explanations every row says what it measures, after its value
    explained = format_stats(stats).splitlines()
    assert len(explained) == len(stats)
    for line, (key, value) in zip(explained, stats.items(), strict=True):
        name, text, *words = line.split()
        assert name == key and words, line
        assert " ".join(words) == STAT_HELP[key]
        assert text == ("-" if value is None else text)
    row = next(line for line in explained if line.startswith("oracle_minFDE_1"))
    assert row.split()[1] == "-"


def test_every_stat_is_explained_and_counts_are_pluralised() -> None:
    a = _scene([_line((0, 0), (1, 0))])
    assert set(scene_stats(_ListSource([a]), progress=False)) == set(STAT_HELP)
    assert plural(1, "scene") == "1 scene"
    assert plural(0, "scene") == "0 scenes" and plural(2, "epoch") == "2 epochs"


def test_has_lane_graph_needs_links_between_lanes() -> None:
    start = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], np.float32)
    fields = dict(
        lane_start=start,
        lane_vector=np.tile(np.array([[2.0, 0.0]], np.float32), (3, 1)),
        is_intersection=np.zeros(3, bool),
        turn_direction=np.zeros(3, np.int64),
        traffic_control=np.zeros(3, bool),
    )
    within = _scene(
        [_line((0, 0), (1, 0))],
        lane_id=np.array([0, 0, 1]),
        lane_edges={"successor": np.array([[0], [1]])},
        **fields,
    )
    assert not has_lane_graph(within)
    within.lane_edges = {"successor": np.array([[0, 1], [1, 2]])}
    assert has_lane_graph(within)


def test_av1_mini_constant_velocity_matches_the_reference() -> None:
    data = data_root()
    if data is None or not (data / "argoverse1_mini" / "val.npz").is_file():
        pytest.skip("Argoverse 1 mini not found in ../shared/data")
    pytest.importorskip("fokd_pyg.data.argoverse1")
    from fokd_pyg.data.registry import open_source

    stats = scene_stats(open_source("av1-mini:val"), progress=False)
    assert stats["cv_minADE_1"] == pytest.approx(4.00, abs=0.01)
    assert stats["cv_minFDE_1"] == pytest.approx(8.27, abs=0.01)
    assert stats["cv_MR_1"] == pytest.approx(0.821, abs=0.002)
    # the lane graph rebuilt from geometry lets the map oracle follow lanes across joins
    assert stats["oracle_minFDE_1"] == pytest.approx(6.385, abs=0.01)
