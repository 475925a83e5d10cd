"""Tests for fokd_pyg/data/argoverse1_map_xml.py: parsing the Argoverse 1 vector map XML
(lane order, attributes, relations, bad lanes) on the hand-written map in fixtures/av1/."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data import argoverse1_map as av1map
from fokd_pyg.data.argoverse1_map import load_vector_map
from fokd_pyg.data.argoverse1_map_xml import parse_vector_map
from fokd_pyg.data.argoverse1_vector_map import MapError, MapWarning
from fokd_pyg.scene import TurnDirection

MAP_DIR = Path(__file__).parent / "fixtures" / "av1" / "map_files"
XML = MAP_DIR / "pruned_argoverse_PIT_10314_vector_map.xml"
TABLE = MAP_DIR / "PIT_10314_tableidx_to_laneid_map.json"


@pytest.fixture(scope="module")
def vm() -> av1map.VectorMap:
    return load_vector_map(MAP_DIR, "PIT")


def _ids(vm: av1map.VectorMap, lanes: np.ndarray) -> list[int]:
    return vm.lane_ids[np.asarray(lanes, np.int64)].tolist()


def test_lanes_are_numbered_in_table_order_else_document_order(vm: av1map.VectorMap) -> None:
    assert vm.lane_ids.tolist() == [106, 109, 101, 102, 103, 104, 105, 107, 108]
    plain = parse_vector_map(XML, "PIT")
    assert plain.lane_ids.tolist() == [104, 101, 102, 105, 103, 107, 108, 109, 106]


def test_attributes_and_centrelines(vm: av1map.VectorMap) -> None:
    k = vm.index(103)
    assert vm.turn_direction[k] == TurnDirection.LEFT
    assert vm.is_intersection[k] and vm.traffic_control[k]
    assert vm.turn_direction[vm.index(107)] == TurnDirection.RIGHT
    assert not vm.is_intersection[vm.index(101)] and not vm.traffic_control[vm.index(101)]
    np.testing.assert_array_equal(
        vm.centerline(vm.index(101)), [[1000.0, 2000.0], [1010.0, 2000.0], [1020.0, 2000.0]]
    )
    assert vm.points.dtype == np.float64
    np.testing.assert_array_equal(vm.bounds[vm.index(109)], [1105.0, 2095.0, 1130.0, 2120.0])


def test_relations_are_lane_numbers(vm: av1map.VectorMap) -> None:
    i = vm.index
    assert _ids(vm, vm.successors_of(i(101))) == [103]
    assert _ids(vm, vm.predecessors_of(i(101))) == [104]
    assert _ids(vm, vm.successors_of(i(104))) == [101]
    assert _ids(vm, vm.predecessors_of(i(103))) == [101]
    assert vm.successors_of(i(106)).size == 0
    assert vm.left[i(101)] == i(102) and vm.right[i(101)] == -1
    assert vm.right[i(102)] == i(101) and vm.left[i(102)] == i(105)
    assert vm.left[i(105)] == i(102)  # opposing lanes name each other as left neighbour


_TAGS = """
    <tag k="has_traffic_control" v="False"/>
    <tag k="turn_direction" v="NONE"/>
    <tag k="is_intersection" v="False"/>
    <tag k="l_neighbor_id" v="None"/>
    <tag k="r_neighbor_id" v="None"/>"""


def _write_map(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "pruned_argoverse_PIT_10314_vector_map.xml"
    nodes = """
  <node id="1" x="0.0" y="0.0"/>
  <node id="2" x="10.0" y="0.0"/>
  <node id="3" x="20.0" y="0.0"/>"""
    path.write_text(f"<ArgoverseVectorMap>{nodes}{body}\n</ArgoverseVectorMap>\n")
    return path


def _way(lane_id: str, refs: list[str], extra: str = "", tags: str = _TAGS) -> str:
    nds = "".join(f'\n    <nd ref="{r}"/>' for r in refs)
    return f'\n  <way lane_id="{lane_id}">{tags}{nds}{extra}\n  </way>'


def test_lane_without_centreline_is_skipped_with_a_warning(tmp_path: Path) -> None:
    path = _write_map(tmp_path, _way("7", ["1", "2"]) + _way("8", []))
    with pytest.warns(MapWarning, match=r"no centreline.*: 8") as record:
        vm = parse_vector_map(path)
    assert str(path) in str(record[0].message)
    assert vm.lane_ids.tolist() == [7]


def test_dangling_predecessor_is_dropped_with_a_warning(tmp_path: Path) -> None:
    extra = '\n    <tag k="predecessor" v="99"/>\n    <tag k="successor" v="8"/>'
    path = _write_map(tmp_path, _way("7", ["1", "2"], extra) + _way("8", ["2", "3"]))
    with pytest.warns(MapWarning, match=r"predecessor ids naming no lane.*7 \(predecessor 99\)"):
        vm = parse_vector_map(path)
    assert vm.lane_ids.tolist() == [7, 8]
    assert vm.predecessors_of(0).size == 0
    assert vm.successors_of(0).tolist() == [1]


def test_non_numeric_coordinate_skips_the_lane(tmp_path: Path) -> None:
    body = '\n  <node id="4" x="abc" y="1.0"/>' + _way("7", ["1", "2"]) + _way("9", ["2", "4"])
    path = _write_map(tmp_path, body)
    with pytest.warns(MapWarning, match=r"non-numeric node coordinate.*9 \(node 4\)") as record:
        vm = parse_vector_map(path)
    assert str(path) in str(record[0].message)
    assert vm.lane_ids.tolist() == [7]


def test_other_bad_lanes_are_skipped(tmp_path: Path) -> None:
    bad_turn = _TAGS.replace('v="NONE"', 'v="UTURN"')
    body = (
        _way("7", ["1", "2", "2", "3"])  # a repeated vertex is merged
        + _way("8", ["1", "5"])  # unknown node
        + _way("x", ["1", "2"])  # non-numeric lane id
        + _way("10", ["2", "2"])  # one distinct vertex
        + _way("11", ["1", "2"], tags=bad_turn)
        + _way("7", ["2", "3"])  # duplicate id
        + _way("12", ["1", "3"], '\n    <tag k="successor" v="seven"/>')
    )
    path = _write_map(tmp_path, body)
    with pytest.warns(MapWarning) as record:
        vm = parse_vector_map(path)
    text = "\n".join(str(w.message) for w in record)
    for expected in (
        "unknown nodes, skipped (1): 8 (node 5)",
        "numeric lane_id, skipped (1): 'x'",
        "two distinct vertices, skipped (1): 10",
        "bad tag, skipped (1): 11 (turn_direction='UTURN')",
        "duplicate lane ids, later ways skipped (1): 7",
        "non-numeric successor ids, dropped (1): 12 (successor 'seven')",
    ):
        assert expected in text
    assert vm.lane_ids.tolist() == [7, 12]
    np.testing.assert_array_equal(vm.centerline(0), [[0, 0], [10, 0], [20, 0]])


def test_malformed_xml_raises_map_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.xml"
    path.write_text("<ArgoverseVectorMap><node id='1' x='0' y='0'>")
    with pytest.raises(MapError, match="broken.xml"):
        parse_vector_map(path)
