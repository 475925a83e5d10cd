"""Tests for fokd_pyg/data/argoverse1_map.py: a city's map parsed once per process, the
``.npz`` cache keyed by the file bytes, and a missing city map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data import argoverse1_map as av1map
from fokd_pyg.data.argoverse1_map import MapNotFoundError, load_vector_map, parse_vector_map

MAP_DIR = Path(__file__).parent / "fixtures" / "av1" / "map_files"
XML = MAP_DIR / "pruned_argoverse_PIT_10314_vector_map.xml"
TABLE = MAP_DIR / "PIT_10314_tableidx_to_laneid_map.json"


def _ids(vm: av1map.VectorMap, lanes: np.ndarray) -> list[int]:
    return vm.lane_ids[np.asarray(lanes, np.int64)].tolist()


def test_parsed_once_per_process_and_npz_cache(tmp_path: Path, monkeypatch) -> None:
    assert load_vector_map(MAP_DIR, "PIT") is load_vector_map(MAP_DIR, "PIT")
    monkeypatch.setattr(av1map, "_MAPS", {})
    first = load_vector_map(MAP_DIR, "PIT", cache_dir=tmp_path)
    files = list(tmp_path.glob("av1-map-PIT-*.npz"))
    assert len(files) == 1
    monkeypatch.setattr(av1map, "_MAPS", {})

    def no_parse(*args, **kwargs):
        raise AssertionError("parsed although the npz cache exists")

    monkeypatch.setattr(av1map, "parse_vector_map", no_parse)
    again = load_vector_map(MAP_DIR, "PIT", cache_dir=tmp_path)
    cached = again.arrays()
    for name, value in first.arrays().items():
        np.testing.assert_array_equal(cached[name], value)
        assert cached[name].dtype == value.dtype
    assert _ids(again, again.lanes_in_box(np.array([1010.0, 2000.0]))) == _ids(
        first, first.lanes_in_box(np.array([1010.0, 2000.0]))
    )


def test_cache_follows_the_file_bytes(tmp_path: Path) -> None:
    (tmp_path / XML.name).write_text(XML.read_text())
    before = load_vector_map(tmp_path, "PIT")
    text = XML.read_text().replace('x="1310.0"', 'x="1311.0"')
    (tmp_path / XML.name).write_text(text)
    after = load_vector_map(tmp_path, "PIT")
    assert after is not before
    assert after.centerline(after.index(106))[1, 0] == 1311.0


def test_missing_city_map_names_city_and_file(tmp_path: Path) -> None:
    with pytest.raises(MapNotFoundError) as info:
        load_vector_map(MAP_DIR, "MIA")
    assert "'MIA'" in str(info.value)
    assert str(MAP_DIR / "pruned_argoverse_MIA_10316_vector_map.xml") in str(info.value)
    with pytest.raises(MapNotFoundError, match="not found"):
        parse_vector_map(tmp_path / "nope.xml")
