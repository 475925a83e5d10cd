"""Tests for fokd_pyg.data.argoverse2 and fokd_pyg.data.argoverse2_files on the real
Argoverse 2 scenario and broken copies, with the direct reader and through av2."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fokd_pyg.data.argoverse2 import Argoverse2, Av2Scenario, load_scenario
from fokd_pyg.data.registry import open_source
from fokd_pyg.scene import AgentType, SceneError

SCENARIO = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
NEEDS_AV2 = "the av2 package is not installed: pip install 'fokd-pyg[av2]' to run Argoverse 2 tests"


@pytest.fixture(scope="module")
def scenario_dir(shared_data: Path) -> Path:
    folder = shared_data / "argoverse2" / "motion_forecasting" / SCENARIO
    if not (folder / f"scenario_{SCENARIO}.parquet").is_file():
        pytest.skip(f"{folder} has no scenario parquet: Argoverse 2 tests need it")
    return folder


@pytest.fixture(scope="module")
def real(scenario_dir: Path) -> Av2Scenario:
    """The real scenario through the default, direct reader."""
    return Argoverse2(scenario_dir.parent).scenario(0)


@pytest.fixture(scope="module")
def reference(scenario_dir: Path) -> Av2Scenario:
    """The real scenario through av2's loaders."""
    pytest.importorskip("av2", reason=NEEDS_AV2)
    return Argoverse2(scenario_dir.parent, reader="av2").scenario(0)


@pytest.fixture(params=["direct", "av2"])
def reader(request: pytest.FixtureRequest) -> str:
    if request.param == "av2":
        pytest.importorskip("av2", reason=NEEDS_AV2)
    return str(request.param)


@pytest.fixture(scope="module")
def frame(scenario_dir: Path) -> Any:
    pd = pytest.importorskip("pandas", reason="pandas writes the broken parquet copies")
    return pd.read_parquet(scenario_dir / f"scenario_{SCENARIO}.parquet")


def _copy(scenario_dir: Path, tmp_path: Path) -> tuple[Path, Path]:
    folder = tmp_path / SCENARIO
    shutil.copytree(scenario_dir, folder)
    return folder / f"scenario_{SCENARIO}.parquet", folder / f"log_map_archive_{SCENARIO}.json"


def _error(
    parquet: Path, map_json: Path, field: str, match: str, file: Path, reader: str = "direct"
) -> SceneError:
    with pytest.raises(SceneError, match=match) as info:
        load_scenario(parquet, map_json, reader=reader)
    err = info.value
    assert err.field == field and err.scene_id == f"av2-{SCENARIO}"
    assert str(file) in str(err) and repr(field) in str(err)
    return err


# --- the real scenario -------------------------------------------------------------


def test_real_scenario_facts(real: Av2Scenario) -> None:
    scene = real.scene
    assert scene.scene_id == f"av2-{SCENARIO}" and scene.city == "austin"
    assert (scene.num_agents, scene.num_steps, scene.historical_steps) == (58, 110, 50)
    assert real.track_ids[scene.focal] == "138951"
    assert scene.av is not None and real.track_ids[scene.av] == "AV"
    assert real.category[scene.focal] == 3  # TrackCategory.FOCAL_TRACK
    assert len(real.map_lane_ids) == 71 and np.unique(scene.lane_id).size == 71
    assert scene.num_lanes == 71 * 9  # 10 centreline points per lane segment
    assert not scene.traffic_control.any()
    assert scene.source and scene.source.endswith(f"scenario_{SCENARIO}.parquet")


def test_tracks_match_the_parquet(real: Av2Scenario, frame: Any) -> None:
    scene = real.scene
    assert scene.valid.sum() == len(frame)
    row = frame[(frame.track_id == "138951") & (frame.timestep == 49)].iloc[0]
    np.testing.assert_allclose(scene.positions[scene.focal, 49], [row.position_x, row.position_y])
    expected = {"vehicle": AgentType.VEHICLE, "pedestrian": AgentType.PEDESTRIAN}
    expected |= dict.fromkeys(("static", "background", "riderless_bicycle"), AgentType.STATIC)
    types = frame.groupby("track_id").object_type.first()
    for a, track in enumerate(real.track_ids):
        assert scene.agent_type[a] == expected[types[track]], track
    steps = frame[frame.track_id == real.track_ids[3]].timestep.to_numpy()
    np.testing.assert_array_equal(np.flatnonzero(scene.valid[3]), np.sort(steps))


def test_lane_attributes_match_the_map_json(real: Av2Scenario, scenario_dir: Path) -> None:
    scene = real.scene
    lanes = json.loads((scenario_dir / f"log_map_archive_{SCENARIO}.json").read_text())
    lanes = lanes["lane_segments"]
    assert sorted(int(k) for k in lanes) == real.map_lane_ids.tolist()
    for k, map_id in enumerate(real.map_lane_ids):
        seg = scene.lane_id == k
        assert (scene.is_intersection[seg] == lanes[str(map_id)]["is_intersection"]).all()
        assert np.unique(scene.turn_direction[seg]).size == 1
    # the map's own stored centreline ends where the interpolated one does
    first = lanes[str(real.map_lane_ids[0])]["centerline"]
    seg = np.flatnonzero(scene.lane_id == 0)
    np.testing.assert_allclose(scene.lane_start[seg[0]], [first[0]["x"], first[0]["y"]], atol=0.5)


def test_lane_graph_edges(real: Av2Scenario, scenario_dir: Path) -> None:
    scene = real.scene
    edges = scene.lane_edges
    np.testing.assert_array_equal(edges["predecessor"], edges["successor"][::-1])
    src, dst = edges["successor"]
    cross = scene.lane_id[src] != scene.lane_id[dst]
    within = ~cross
    np.testing.assert_array_equal(dst[within], src[within] + 1)
    assert within.sum() == 71 * 8
    end = scene.lane_start[src] + scene.lane_vector[src]
    np.testing.assert_allclose(end[cross], scene.lane_start[dst[cross]], atol=0.05)
    lanes = json.loads((scenario_dir / f"log_map_archive_{SCENARIO}.json").read_text())
    present = {str(m) for m in real.map_lane_ids}
    expected = sum(
        sum(str(s) in present for s in lane["successors"])
        for lane in lanes["lane_segments"].values()
    )
    assert cross.sum() == expected
    mid = scene.lane_start + 0.5 * scene.lane_vector
    for rel, sign in (("left", 1.0), ("right", -1.0)):
        a, b = edges[rel]
        assert a.size > 0
        assert (scene.lane_id[a] != scene.lane_id[b]).all()
        v, d = scene.lane_vector[a], mid[b] - mid[a]
        side = v[:, 0] * d[:, 1] - v[:, 1] * d[:, 0]
        assert (np.sign(side) == sign).all(), rel  # the neighbour lies on that side
        assert np.linalg.norm(d, axis=1).max() < 6.0


def test_folder_forms_registry_and_cache_key(scenario_dir: Path, tmp_path: Path) -> None:
    single = Argoverse2(scenario_dir)
    assert len(single) == 1 and single[0].scene_id == f"av2-{SCENARIO}"
    src = open_source(f"av2:{scenario_dir.parent}")
    assert isinstance(src, Argoverse2) and len(src) == 1
    key = src.cache_key()
    json.dumps(key)
    parquet, _ = _copy(scenario_dir, tmp_path)
    copy_key = Argoverse2(tmp_path).cache_key()
    os.utime(parquet, ns=(7, 7))
    assert Argoverse2(tmp_path).cache_key()["fingerprint"] == copy_key["fingerprint"]
    data = bytearray(parquet.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, one byte changed, the old times restored
    parquet.write_bytes(bytes(data))
    os.utime(parquet, ns=(7, 7))
    assert Argoverse2(tmp_path).cache_key()["fingerprint"] != copy_key["fingerprint"]
    assert Argoverse2(tmp_path, turn_threshold_deg=45).cache_key() != copy_key
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no scenario_"):
        Argoverse2(tmp_path / "empty")


# --- the direct reader against av2 ---------------------------------------------------


def _assert_same_scene(direct: Any, reference: Any) -> None:
    for field in dataclasses.fields(reference):
        want, got = getattr(reference, field.name), getattr(direct, field.name)
        if isinstance(want, np.ndarray):
            assert got.dtype == want.dtype and got.shape == want.shape, field.name
            np.testing.assert_array_equal(got, want, err_msg=field.name)
        elif isinstance(want, dict):
            assert got.keys() == want.keys(), field.name
            for rel in want:
                assert got[rel].dtype == want[rel].dtype, (field.name, rel)
                np.testing.assert_array_equal(got[rel], want[rel], err_msg=f"{field.name} {rel}")
        else:
            assert got == want, field.name


def test_direct_reader_equals_av2(real: Av2Scenario, reference: Av2Scenario) -> None:
    """Every field of the scene, bit for bit, and the side information."""
    _assert_same_scene(real.scene, reference.scene)
    assert real.track_ids == reference.track_ids
    np.testing.assert_array_equal(real.category, reference.category)
    np.testing.assert_array_equal(real.map_lane_ids, reference.map_lane_ids)


def test_direct_reader_needs_no_av2(
    scenario_dir: Path, monkeypatch: pytest.MonkeyPatch, real: Av2Scenario
) -> None:
    import sys

    for name in [m for m in sys.modules if m == "av2" or m.startswith("av2.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "av2", None)  # `import av2` now fails
    scene = Argoverse2(scenario_dir)[0]
    _assert_same_scene(scene, real.scene)
    with pytest.raises(ImportError, match="reader='av2' needs the av2 package"):
        Argoverse2(scenario_dir, reader="av2")
    with pytest.raises(ValueError, match="reader must be one of"):
        Argoverse2(scenario_dir, reader="pandas")


# --- bad input -----------------------------------------------------------------------


def test_wrong_schema_parquet(reader: str, scenario_dir: Path, tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    parquet, map_json = _copy(scenario_dir, tmp_path)
    pq.write_table(pa.table({"track_id": ["1"], "x": [1.0]}), parquet)
    _error(parquet, map_json, "observed", "missing column", parquet, reader=reader)
    table = pq.read_table(scenario_dir / parquet.name)
    i = table.schema.get_field_index("timestep")
    table = table.set_column(i, "timestep", pa.compute.cast(table["timestep"], pa.string()))
    pq.write_table(table, parquet)
    _error(
        parquet,
        map_json,
        "timestep",
        "expected a integer column, got string",
        parquet,
        reader=reader,
    )
    parquet.write_bytes(b"not a parquet file")
    _error(parquet, map_json, "<file>", "unreadable parquet", parquet, reader=reader)


def test_empty_parquet(reader: str, scenario_dir: Path, tmp_path: Path, frame: Any) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    frame.iloc[:0].to_parquet(parquet)
    _error(parquet, map_json, "positions", "empty scene", parquet, reader=reader)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_position(
    reader: str, scenario_dir: Path, tmp_path: Path, frame: Any, value: float
) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    bad = frame.copy()
    bad.loc[(bad.track_id == "138951") & (bad.timestep == 10), "position_x"] = value
    bad.to_parquet(parquet)
    err = _error(parquet, map_json, "positions", "non-finite", parquet, reader=reader)
    focal = sorted(frame.track_id.unique()).index("138951")
    assert f"agent {focal}, step 10" in str(err)


def test_focal_unobserved_or_missing(
    reader: str, scenario_dir: Path, tmp_path: Path, frame: Any
) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    frame[~((frame.track_id == "138951") & (frame.timestep == 49))].to_parquet(parquet)
    _error(parquet, map_json, "focal", "current step 49", parquet, reader=reader)
    bad = frame.copy()
    bad["focal_track_id"] = "no-such-track"
    bad.to_parquet(parquet)
    _error(parquet, map_json, "focal_track_id", "no-such-track", parquet, reader=reader)


def test_unknown_object_type(reader: str, scenario_dir: Path, tmp_path: Path, frame: Any) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    bad = frame.copy()
    bad.loc[bad.track_id == "138951", "object_type"] = "spaceship"
    bad.to_parquet(parquet)
    _error(parquet, map_json, "object_type", "spaceship", parquet, reader=reader)


def test_zero_length_lane(reader: str, scenario_dir: Path, tmp_path: Path) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    data = json.loads(map_json.read_text())
    map_id, lane = next(iter(data["lane_segments"].items()))
    point = dict(lane["left_lane_boundary"][0])
    lane["left_lane_boundary"] = [point, dict(point)]
    lane["right_lane_boundary"] = [point, dict(point)]
    map_json.write_text(json.dumps(data))
    _error(parquet, map_json, "lane_vector", f"lane segment {map_id}", map_json, reader=reader)


def test_missing_or_broken_map(reader: str, scenario_dir: Path, tmp_path: Path) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    map_json.write_text('{"lane_segments": ')
    _error(parquet, map_json, "<map>", "could not read the map", map_json, reader=reader)
    map_json.unlink()
    _error(parquet, map_json, "<map>", "not found", map_json, reader=reader)


def test_bad_steps_and_categories(
    reader: str, scenario_dir: Path, tmp_path: Path, frame: Any
) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    pd = pytest.importorskip("pandas")
    twice = frame[(frame.track_id == "138951") & (frame.timestep == 20)]
    pd.concat([frame, twice]).to_parquet(parquet)
    _error(parquet, map_json, "timestep", "track 138951: two states at step 20", parquet, reader)
    bad = frame.copy()
    bad.loc[(bad.track_id == "138951") & (bad.timestep == 20), "timestep"] = 110
    bad.to_parquet(parquet)
    _error(
        parquet, map_json, "timestep", r"track 138951: step 110 not in \[0, 110\)", parquet, reader
    )
    bad = frame.copy()
    bad.loc[bad.track_id == "138951", "object_category"] = 7
    bad.to_parquet(parquet)
    _error(parquet, map_json, "object_category", "7", parquet, reader)


def test_map_without_its_keys(scenario_dir: Path, tmp_path: Path) -> None:
    parquet, map_json = _copy(scenario_dir, tmp_path)
    data = json.loads(map_json.read_text())
    next(iter(data["lane_segments"].values())).pop("right_lane_boundary")
    map_json.write_text(json.dumps(data))
    _error(parquet, map_json, "<map>", "could not read the map .*right_lane_boundary", map_json)
    map_json.write_text(json.dumps({"drivable_areas": {}}))
    _error(parquet, map_json, "<map>", "could not read the map .*lane_segments", map_json)


def test_null_values_are_named(scenario_dir: Path, tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    parquet, map_json = _copy(scenario_dir, tmp_path)
    table = pq.read_table(scenario_dir / parquet.name)
    ids = table["track_id"].to_pylist()
    ids[5] = None
    table = table.set_column(table.schema.get_field_index("track_id"), "track_id", pa.array(ids))
    pq.write_table(table, parquet)
    _error(parquet, map_json, "track_id", "1 rows without a value", parquet)
