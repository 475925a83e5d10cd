"""Tests for fokd_pyg.data.argoverse1_raw on the hand-written CSVs and map in fixtures/av1/.

Scene 1 (``data/1.csv``): the focal agent drives east along lane 101 and is at
(1010, 2000) at step 19, so the 200 m square is x in [910, 1110], y in [1900, 2100].
Its lanes, in the map's table order, and their segments:

====  =======  ========  ==============================================
lane  map id   segments  notes
====  =======  ========  ==============================================
0     109      0         bounding box overlaps the square, line outside
1     101      1, 2      east; left 102; predecessor 104, successor 103
2     102      3, 4      east; left 105 (oncoming), right 101
3     103      5, 6      left turn, intersection, traffic control
4     104      7         east, ends where 101 starts
5     105      8         west; left 102
6     107      9         right turn; touches the square at x = 1110
====  =======  ========  ==============================================
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.argoverse1_raw import Argoverse1, find_map_dir
from fokd_pyg.data.source import SceneSource
from fokd_pyg.graph import build_graph
from fokd_pyg.scene import SceneError, TurnDirection

ROOT = Path(__file__).parent / "fixtures" / "av1"


@pytest.fixture(scope="module")
def source() -> Argoverse1:
    return Argoverse1(ROOT)


def test_source_protocol_and_discovery(source: Argoverse1) -> None:
    assert isinstance(source, SceneSource)
    assert len(source) == 2
    assert [f.name for f in source.files] == ["1.csv", "2.csv"]
    assert source.map_dir == (ROOT / "map_files").resolve()
    assert source.name == "av1-av1"
    # the map is found from the data folder too (in its parent)
    assert Argoverse1(ROOT / "data").map_dir == source.map_dir
    assert find_map_dir(ROOT / "data" / "1.csv") == source.map_dir


def test_tracks_come_from_the_csv_parser(source: Argoverse1) -> None:
    scene = source[0]
    assert scene.scene_id == "av1-av1-1" and scene.city == "PIT"
    assert scene.num_agents == 3 and scene.focal == 0 and scene.av == 1
    np.testing.assert_array_equal(scene.positions[0, 19], [1010.0, 2000.0])
    assert scene.valid[2].sum() == 20 and scene.valid[2, 10:30].all()
    assert scene.source == str((ROOT / "data" / "1.csv").resolve())


def test_lanes_and_attributes_by_hand(source: Argoverse1) -> None:
    seq = source.load(0)
    scene = seq.scene
    assert seq.map_lane_ids.tolist() == [109, 101, 102, 103, 104, 105, 107]
    assert scene.lane_id.tolist() == [0, 1, 1, 2, 2, 3, 3, 4, 5, 6]
    np.testing.assert_array_equal(scene.lane_start[1:3], [[1000, 2000], [1010, 2000]])
    np.testing.assert_array_equal(scene.lane_vector[1:3], [[10, 0], [10, 0]])
    np.testing.assert_array_equal(scene.lane_start[8], [1020, 2007.6])
    np.testing.assert_array_equal(scene.lane_vector[8], [-18, 0])
    np.testing.assert_array_equal(scene.lane_vector[6], [10, 5])
    left, right, none = TurnDirection.LEFT, TurnDirection.RIGHT, TurnDirection.NONE
    assert scene.turn_direction.tolist() == [none] * 5 + [left, left] + [none] * 2 + [right]
    assert scene.is_intersection.tolist() == [False] * 5 + [True, True] + [False] * 3
    assert scene.traffic_control.tolist() == scene.is_intersection.tolist()
    assert scene.lane_start.dtype == np.float64


def test_connectivity_by_hand(source: Argoverse1) -> None:
    edges = source[0].lane_edges
    # within lanes 1->2, 3->4, 5->6; 101 -> 103 joins segment 2 to 5, 104 -> 101 joins 7 to 1
    assert edges["successor"].T.tolist() == [[1, 2], [2, 5], [3, 4], [5, 6], [7, 1]]
    assert edges["predecessor"].T.tolist() == [[1, 7], [2, 1], [4, 3], [5, 2], [6, 5]]
    # every segment to the nearest-midpoint segment of the neighbour lane: 101's segments
    # face 102's; both of 102's face 105's single segment, whose midpoint (1011, 2007.6)
    # is nearest to 102's second segment (midpoint 1015 against 1005)
    assert edges["left"].T.tolist() == [[1, 3], [2, 4], [3, 8], [4, 8], [8, 4]]
    assert edges["right"].T.tolist() == [[3, 1], [4, 2]]


def test_second_scene_selects_only_the_far_lane(source: Argoverse1) -> None:
    seq = source.load(1)
    assert seq.map_lane_ids.tolist() == [106]
    assert seq.scene.num_lanes == 1 and seq.scene.av == 1
    assert all(e.shape == (2, 0) for e in seq.scene.lane_edges.values())


def test_predecessor_only_links_are_successors_too(tmp_path: Path) -> None:
    # drop 104's successor tag: 101's predecessor tag alone must still join 104 -> 101
    shutil.copytree(ROOT, tmp_path / "av1")
    xml = tmp_path / "av1" / "map_files" / "pruned_argoverse_PIT_10314_vector_map.xml"
    xml.write_text(xml.read_text().replace('<tag k="successor" v="101"/>', ""))
    edges = Argoverse1(tmp_path / "av1")[0].lane_edges
    assert [7, 1] in edges["successor"].T.tolist()


def test_flat_folder_with_map_dir(tmp_path: Path) -> None:
    shutil.copy(ROOT / "data" / "2.csv", tmp_path / "2.csv")
    src = Argoverse1(tmp_path, map_dir=ROOT / "map_files")
    assert len(src) == 1 and src.load(0).map_lane_ids.tolist() == [106]


def test_no_map_folder_is_refused(tmp_path: Path) -> None:
    shutil.copy(ROOT / "data" / "2.csv", tmp_path / "2.csv")
    if any((p / "map_files").is_dir() for p in tmp_path.parents):
        pytest.skip("a map_files/ folder above the temporary folder")
    with pytest.raises(FileNotFoundError, match="map_files"):
        Argoverse1(tmp_path)


def test_scene_of_a_city_without_map_names_city_and_file(tmp_path: Path) -> None:
    text = (ROOT / "data" / "2.csv").read_text().replace(",PIT", ",MIA")
    (tmp_path / "5.csv").write_text(text)
    src = Argoverse1(tmp_path, map_dir=ROOT / "map_files")
    with pytest.raises(SceneError) as info:
        src[0]
    assert info.value.field == "city" and info.value.scene_id.endswith("-5")
    assert "'MIA'" in str(info.value)
    assert "pruned_argoverse_MIA_10316_vector_map.xml" in str(info.value)


def test_malformed_csv_errors_pass_through(tmp_path: Path) -> None:
    text = (ROOT / "data" / "2.csv").read_text().replace("1300.0", "abc", 1)
    (tmp_path / "6.csv").write_text(text)
    with pytest.raises(SceneError, match="not a number"):
        Argoverse1(tmp_path, map_dir=ROOT / "map_files")[0]


def test_cache_key_tracks_csvs_and_map(tmp_path: Path) -> None:
    shutil.copytree(ROOT, tmp_path / "av1")
    root = tmp_path / "av1"
    key = Argoverse1(root).cache_key()
    assert key == Argoverse1(root).cache_key()
    assert key["kind"] == "av1" and key["files"] == 2
    csv = root / "data" / "2.csv"
    csv.write_text(csv.read_text().replace("1996.0", "1996.5", 1))
    changed = Argoverse1(root).cache_key()
    assert changed["fingerprint"] != key["fingerprint"]
    assert changed["map_fingerprint"] == key["map_fingerprint"]
    xml = root / "map_files" / "pruned_argoverse_PIT_10314_vector_map.xml"
    xml.write_text(xml.read_text().replace('x="1310.0"', 'x="1311.0"'))
    assert Argoverse1(root).cache_key()["map_fingerprint"] != changed["map_fingerprint"]
    assert Argoverse1(root, half_size=50.0).cache_key()["half_size"] == 50.0


def test_pickles_and_builds_graphs(source: Argoverse1) -> None:
    clone = pickle.loads(pickle.dumps(source))
    scene = clone[0]
    graph = build_graph(scene)
    assert graph["lane"].num_nodes > 0
    assert graph["lane", "left", "lane"].edge_index.shape[0] == 2
