"""Tests for fokd_pyg.data.lane_topology: hand cases, the map fixture, and agreement with
the true lane graphs of the synthetic town and the Argoverse 2 maps (floors set a margin
below the values measured when the rule was written)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.lane_topology import (
    NeighbourRule,
    box_candidates,
    edge_scores,
    lane_pair_edges,
    lane_pairs,
    lane_ranges,
    neighbour_pairs,
    rebuild_lane_edges,
    successor_pairs,
)

FIXTURE = Path(__file__).parent / "fixtures" / "av1"


def _lanes(*lines: list[list[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments of polylines given as vertex lists (lane k = the k-th polyline)."""
    pts = [np.asarray(line, np.float64) for line in lines]
    start = np.concatenate([p[:-1] for p in pts])
    vector = np.concatenate([np.diff(p, axis=0) for p in pts])
    lane_id = np.concatenate([np.full(len(p) - 1, k) for k, p in enumerate(pts)])
    return start, vector, lane_id


def _pairs(edges: np.ndarray) -> list[list[int]]:
    return edges.T.tolist()


def test_lane_ranges() -> None:
    first, stop = lane_ranges(np.array([4, 4, 2, 7, 7, 7]))
    assert first.tolist() == [0, 2, 3] and stop.tolist() == [2, 3, 6]
    assert lane_ranges(np.zeros(0, np.int64))[0].size == 0


@pytest.mark.parametrize("seed", range(4))
def test_box_candidates_are_every_meeting_pair(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # integer corners, so that many boxes touch the squares exactly (closed boxes meet)
    lo = rng.integers(-30, 30, size=(200, 2)).astype(np.float64)
    hi = lo + rng.integers(0, 6, size=(200, 2))
    centre = rng.integers(-35, 35, size=(150, 2)).astype(np.float64)
    reach = 3.0
    i, j = box_candidates(lo, hi, centre, reach)
    meets = (
        (lo[None, :, 0] <= centre[:, None, 0] + reach)
        & (hi[None, :, 0] >= centre[:, None, 0] - reach)
        & (lo[None, :, 1] <= centre[:, None, 1] + reach)
        & (hi[None, :, 1] >= centre[:, None, 1] - reach)
    )
    assert np.unique(i * 200 + j).size == i.size  # no pair twice
    assert sorted(zip(i.tolist(), j.tolist())) == [tuple(p) for p in np.argwhere(meets).tolist()]
    assert all(x.size == 0 for x in box_candidates(lo[:0], hi[:0], centre, reach))


def test_successors_within_one_centimetre() -> None:
    start, vector, lane_id = _lanes(
        [[0, 0], [5, 0], [10, 0]],  # 0
        [[10.009, 0], [20, 0]],  # 1: starts 9 mm from 0's end
        [[10, 0.011], [10, 10]],  # 2: 11 mm away
        [[20, 0], [30, 0]],  # 3: starts exactly at 1's end
        [[-5, 0], [0, 0]],  # 4: ends at 0's start
    )
    assert _pairs(successor_pairs(start, vector, lane_id)) == [[0, 1], [1, 3], [4, 0]]
    assert _pairs(successor_pairs(start, vector, lane_id, tolerance=0.02)) == [
        [0, 1],
        [0, 2],
        [1, 3],
        [4, 0],
    ]
    edges = lane_pair_edges(start, vector, lane_id, successor_pairs(start, vector, lane_id))
    # segments: lane 0 -> 0, 1; lane 1 -> 2; lane 2 -> 3; lane 3 -> 4; lane 4 -> 5
    assert _pairs(edges["successor"]) == [[0, 1], [1, 2], [2, 4], [5, 0]]
    assert _pairs(edges["predecessor"]) == [[0, 5], [1, 0], [2, 1], [4, 2]]
    assert set(edges) == {"successor", "predecessor"}


def test_neighbours_by_hand() -> None:
    start, vector, lane_id = _lanes(
        [[0, 0], [10, 0], [20, 0], [30, 0]],  # 0 east
        [[0, 3.5], [10, 3.5], [20, 3.5], [30, 3.5]],  # 1 east, 3.5 m left of 0
        [[30, 7], [14, 7], [0, 7]],  # 2 west, oncoming, 3.5 m left of 1
        [[0, -6], [30, -6]],  # 3 east, 6 m right of 0: too far
        [[15, -10], [15, 10]],  # 4 north, crossing
        [[0, -7], [30, -7]],  # 5 east, 1 m right of 3: too close
    )
    sides = neighbour_pairs(start, vector, lane_id)
    assert _pairs(sides["left"]) == [[0, 1], [1, 2], [2, 1]]
    assert _pairs(sides["right"]) == [[1, 0]]
    same = neighbour_pairs(start, vector, lane_id, NeighbourRule(opposite=False))
    assert _pairs(same["left"]) == [[0, 1]] and _pairs(same["right"]) == [[1, 0]]
    wide = neighbour_pairs(start, vector, lane_id, NeighbourRule(max_offset=6.5))
    assert [0, 3] in _pairs(wide["right"]) and [3, 0] in _pairs(wide["left"])
    # segment level: every segment to the nearest-midpoint segment of the neighbour lane
    edges = rebuild_lane_edges(start, vector, lane_id)
    assert _pairs(edges["right"]) == [[3, 0], [4, 1], [5, 2]]
    assert _pairs(edges["left"]) == [[0, 3], [1, 4], [2, 5], [3, 7], [4, 6], [5, 6], [6, 5], [7, 3]]


def test_short_overlap_is_not_a_neighbour() -> None:
    start, vector, lane_id = _lanes(
        [[0, 0], [10, 0], [20, 0], [30, 0]],  # 0: 30 m
        [[25, 3.5], [40, 3.5], [55, 3.5]],  # 1: beside 0 for 5 m of 30
    )
    sides = neighbour_pairs(start, vector, lane_id)
    assert sides["left"].shape == (2, 0) and sides["right"].shape == (2, 0)
    loose = neighbour_pairs(start, vector, lane_id, NeighbourRule(min_share=0.1))
    # 0's last segment sees 1 on its left; no midpoint of 1 lies beside 0
    assert _pairs(loose["left"]) == [[0, 1]] and loose["right"].shape == (2, 0)


def test_scores_and_lane_pairs() -> None:
    lane_id = np.array([0, 0, 1, 2, 2])
    edges = np.array([[0, 1, 3, 1], [1, 2, 0, 3]])
    assert _pairs(lane_pairs(edges, lane_id)) == [[0, 1], [0, 2], [2, 0]]
    assert edge_scores(np.array([[0, 1], [1, 2]]), np.array([[0, 1, 5], [1, 0, 5]])) == (1, 2, 3)


def test_rebuild_matches_the_map_on_the_fixture() -> None:
    from fokd_pyg.data.argoverse1_raw import Argoverse1

    scene = Argoverse1(FIXTURE)[0]
    rebuilt = rebuild_lane_edges(scene.lane_start, scene.lane_vector, scene.lane_id)
    assert set(rebuilt) == set(scene.lane_edges)
    for name, edges in scene.lane_edges.items():
        np.testing.assert_array_equal(rebuilt[name], edges, err_msg=name)


def _score(scenes, rule: NeighbourRule) -> tuple[float, float]:
    tp = pred = true = 0
    for s in scenes:
        sides = neighbour_pairs(s.lane_start, s.lane_vector, s.lane_id, rule)
        for name in ("left", "right"):
            counts = edge_scores(sides[name], lane_pairs(s.lane_edges[name], s.lane_id))
            tp, pred, true = tp + counts[0], pred + counts[1], true + counts[2]
    return tp / max(pred, 1), tp / max(true, 1)


def test_agrees_with_the_synthetic_town() -> None:
    from fokd_pyg.data.synthetic import SyntheticTown

    town = SyntheticTown(scenes=20, seed=0)
    scenes = [town[i] for i in range(len(town))]
    # the town's neighbours are same-direction lanes only (lanes.py: right joins a lane
    # to the next lane of its road side): compare the rule without oncoming lanes
    precision, recall = _score(scenes, NeighbourRule(opposite=False))
    assert precision >= 0.73 and recall >= 0.97
    # successors: the town's lanes meet end to start
    for s in scenes[:5]:
        rebuilt = successor_pairs(s.lane_start, s.lane_vector, s.lane_id)
        true = lane_pairs(s.lane_edges["successor"], s.lane_id)
        tp, p, t = edge_scores(rebuilt, true)
        assert tp == t and p == t


@pytest.fixture(scope="module")
def av2_scene(shared_data: Path):
    pytest.importorskip("av2")
    from fokd_pyg.data.argoverse2 import Argoverse2

    folder = shared_data / "argoverse2" / "motion_forecasting"
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    return Argoverse2(folder)[0]


def test_agrees_with_the_argoverse2_scenario_map(av2_scene) -> None:
    # the Argoverse 2 map names oncoming lanes as left neighbours: the default rule
    precision, recall = _score([av2_scene], NeighbourRule())
    assert precision >= 0.50 and recall >= 0.88
    # without oncoming lanes most of the left neighbours are missed
    assert _score([av2_scene], dataclasses.replace(NeighbourRule(), opposite=False))[1] < 0.5


def test_agrees_with_the_argoverse2_sensor_log_maps(shared_data: Path) -> None:
    pytest.importorskip("av2")
    from types import SimpleNamespace

    from av2.map.map_api import ArgoverseStaticMap

    from fokd_pyg.data.argoverse2_lanes import av2_lane_arrays
    from fokd_pyg.scene import SceneError

    files = sorted((shared_data / "argoverse2" / "sensor_logs").glob("*/map/log_map_archive_*"))
    if not files:
        pytest.skip("no Argoverse 2 sensor-log maps in ../shared/data")
    scenes = []
    for path in files:
        arrays, _ = av2_lane_arrays(
            ArgoverseStaticMap.from_json(path), 30.0, lambda f, m: SceneError("map", f, m)
        )
        scenes.append(SimpleNamespace(**arrays))
    precision, recall = _score(scenes, NeighbourRule())
    assert precision >= 0.77 and recall >= 0.86


@pytest.fixture(scope="module")
def mini_val(shared_data: Path):
    path = shared_data / "argoverse1_mini" / "val.npz"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    from fokd_pyg.data.argoverse1 import Argoverse1Mini

    return Argoverse1Mini(str(path), lane_topology=False).load()


def test_share_of_mini_lanes_with_a_successor(mini_val) -> None:
    lanes = matched = 0
    for i in range(len(mini_val)):
        s = mini_val[i]
        pairs = successor_pairs(s.lane_start, s.lane_vector, s.lane_id)
        lanes += lane_ranges(s.lane_id)[0].size
        matched += np.unique(pairs[0]).size
    assert 0.88 <= matched / lanes <= 0.91


def test_mini_scenes_carry_the_rebuilt_graph(mini_val) -> None:
    from fokd_pyg.data.argoverse1 import Argoverse1Mini
    from fokd_pyg.data.stats import has_lane_graph

    full = Argoverse1Mini(str(mini_val.path))
    assert full.cache_key() != mini_val.cache_key()
    scene, plain = full[5], mini_val[5]
    assert set(scene.lane_edges) == {"successor", "predecessor", "left", "right"}
    assert has_lane_graph(scene) and not has_lane_graph(plain)
    src, dst = scene.lane_edges["successor"]
    end = scene.lane_start[src] + scene.lane_vector[src]
    np.testing.assert_allclose(end, scene.lane_start[dst], atol=0.011)
    within = scene.lane_id[src] == scene.lane_id[dst]
    np.testing.assert_array_equal(
        np.stack([src[within], dst[within]]), plain.lane_edges["successor"]
    )
    assert scene.lane_edges["left"].shape[1] > 0 and scene.lane_edges["right"].shape[1] > 0
