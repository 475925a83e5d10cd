"""Tests for fokd_pyg/data/argoverse1_vector_map.py: the map's file names and the lane
selection of a scene (box overlap, spatial index) on the hand-written map in fixtures/av1/."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data import argoverse1_map as av1map
from fokd_pyg.data.argoverse1_map import load_vector_map
from fokd_pyg.data.argoverse1_vector_map import MapNotFoundError, vector_map_file

MAP_DIR = Path(__file__).parent / "fixtures" / "av1" / "map_files"
XML = MAP_DIR / "pruned_argoverse_PIT_10314_vector_map.xml"
TABLE = MAP_DIR / "PIT_10314_tableidx_to_laneid_map.json"


@pytest.fixture(scope="module")
def vm() -> av1map.VectorMap:
    return load_vector_map(MAP_DIR, "PIT")


def _ids(vm: av1map.VectorMap, lanes: np.ndarray) -> list[int]:
    return vm.lane_ids[np.asarray(lanes, np.int64)].tolist()


def test_file_names_follow_the_published_layout() -> None:
    assert vector_map_file(MAP_DIR, "PIT") == XML
    assert vector_map_file("m", "MIA").name == "pruned_argoverse_MIA_10316_vector_map.xml"
    with pytest.raises(MapNotFoundError, match="'NYC'"):
        vector_map_file(MAP_DIR, "NYC")


def test_lane_selection_is_centreline_bbox_overlap(vm: av1map.VectorMap) -> None:
    # 200 m square around (1010, 2000): x in [910, 1110], y in [1900, 2100]
    lanes = vm.lanes_in_box(np.array([1010.0, 2000.0]), 100.0)
    # 107 touches the square (x_min = 1110), 108 starts 0.5 m beyond it; the line of 109
    # stays outside the square, but its bounding box overlaps it; 106 is 290 m away
    assert _ids(vm, lanes) == [109, 101, 102, 103, 104, 105, 107]
    assert _ids(vm, vm.lanes_in_box(np.array([1015.0, 2001.9]), 2.0)) == [101, 102]
    assert _ids(vm, vm.lanes_in_box(np.array([1300.0, 2000.0]), 100.0)) == [106]
    assert vm.lanes_in_box(np.array([0.0, 0.0]), 100.0).size == 0


def test_strtree_query_equals_brute_force(vm: av1map.VectorMap) -> None:
    rng = np.random.default_rng(0)
    b = vm.bounds
    for _ in range(200):
        c = rng.uniform([950, 1950], [1350, 2150])
        h = float(rng.uniform(0.5, 120.0))
        brute = np.flatnonzero(
            (b[:, 0] <= c[0] + h)
            & (b[:, 2] >= c[0] - h)
            & (b[:, 1] <= c[1] + h)
            & (b[:, 3] >= c[1] - h)
        )
        np.testing.assert_array_equal(vm.lanes_in_box(c, h), brute)
