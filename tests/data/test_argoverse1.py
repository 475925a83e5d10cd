"""Tests for fokd_pyg.data.argoverse1 (real Argoverse 1 mini files, bad copies in tmp_path)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.argoverse1 import Argoverse1Mini, within_lane_edges
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.source import SceneSource
from fokd_pyg.scene import AgentType, SceneError


@pytest.fixture(scope="module")
def val_path(shared_data: Path) -> Path:
    path = shared_data / "argoverse1_mini" / "val.npz"
    if not path.is_file():
        pytest.skip(f"{path} not found: Argoverse 1 mini tests need it")
    return path


@pytest.fixture(scope="module")
def val(val_path: Path) -> Argoverse1Mini:
    return Argoverse1Mini("val").load()


def _first_scenes(path: Path, k: int) -> dict[str, np.ndarray]:
    """The arrays of the first ``k`` scenes of an Argoverse 1 mini file, as a file of them."""
    with np.load(path, allow_pickle=False) as z:
        d = {name: z[name] for name in z.files}
    a, g = int(d["agent_ptr"][k]), int(d["lane_ptr"][k])
    out = {name: d[name][:k] for name in ("scene_id", "city", "origin")}
    out["agent_ptr"], out["lane_ptr"] = d["agent_ptr"][: k + 1], d["lane_ptr"][: k + 1]
    for name in ("agent_xy", "agent_valid"):
        out[name] = d[name][:a].copy()
    for name in (
        "lane_start",
        "lane_vec",
        "lane_id",
        "lane_turn",
        "lane_control",
        "lane_intersection",
    ):
        out[name] = d[name][:g].copy()
    return out


@pytest.fixture(scope="module")
def small(val_path: Path) -> dict[str, np.ndarray]:
    return _first_scenes(val_path, 3)


def _write(tmp_path: Path, arrays: dict[str, np.ndarray], name: str = "bad.npz") -> Path:
    path = tmp_path / name
    np.savez_compressed(path, **arrays)
    return path


def test_within_lane_edges_hand_case() -> None:
    edges = within_lane_edges(np.array([0, 0, 0, 1, 1, 2]))
    np.testing.assert_array_equal(edges["successor"], [[0, 1, 3], [1, 2, 4]])
    np.testing.assert_array_equal(edges["predecessor"], [[1, 2, 4], [0, 1, 3]])
    assert within_lane_edges(np.array([5]))["successor"].shape == (2, 0)


def test_val_counts_match_format_md(val: Argoverse1Mini) -> None:
    assert isinstance(val, SceneSource)
    assert len(val) == 616
    scenes = [val[i] for i in range(len(val))]
    assert sum(s.num_agents for s in scenes) == 9057
    assert sum(s.num_lanes for s in scenes) == 582801
    assert len({s.scene_id for s in scenes}) == 616
    assert {s.city for s in scenes} <= {"PIT", "MIA"}


def test_train_length_without_loading(shared_data: Path) -> None:
    train = Argoverse1Mini("train")
    assert len(train) == 3552
    assert train._data is None  # len reads only the scene ids


def test_scene_fields(val: Argoverse1Mini, val_path: Path) -> None:
    scene = val[0]
    with np.load(val_path, allow_pickle=False) as z:
        seq_id, n_agents = int(z["scene_id"][0]), int(z["agent_ptr"][1])
    assert scene.scene_id == f"av1-val-{seq_id}"
    assert scene.source == str(val_path.resolve())
    assert (scene.num_agents, scene.num_steps, scene.historical_steps) == (n_agents, 50, 20)
    assert scene.focal == 0 and scene.av is None and scene.dt == pytest.approx(0.1)
    # FORMAT.md: the focal agent is valid at all 50 steps and sits at (0, 0) at step 19.
    assert scene.valid[0].all()
    np.testing.assert_allclose(scene.positions[0, 19], [0.0, 0.0], atol=1e-6)
    assert (scene.agent_type == AgentType.VEHICLE).all()
    assert scene.turn_direction.dtype == np.int64 and scene.lane_id.dtype == np.int64


def test_successor_edges_join_segment_end_to_next_start() -> None:
    scene = Argoverse1Mini("val", lane_topology=False)[5]  # within-lane edges only
    src, dst = scene.lane_edges["successor"]
    assert src.size > 0
    assert (scene.lane_id[src] == scene.lane_id[dst]).all()
    end = scene.lane_start[src] + scene.lane_vector[src]
    np.testing.assert_allclose(end, scene.lane_start[dst], atol=1e-3)
    # every lane of n segments gives n - 1 successor edges
    assert src.size == scene.num_lanes - np.unique(scene.lane_id).size
    assert set(scene.lane_edges) == {"successor", "predecessor"}
    bare = Argoverse1Mini("val", within_lane_edges=False, lane_topology=False)
    assert bare[5].lane_edges == {}


def test_origin_restores_city_frame(val: Argoverse1Mini, val_path: Path) -> None:
    with np.load(val_path, allow_pickle=False) as z:
        origin = z["origin"][2]
    np.testing.assert_array_equal(val.origin(2), origin)
    assert val.origin(2).dtype == np.float64


def test_negative_index_and_out_of_range(val: Argoverse1Mini) -> None:
    assert val[-1].scene_id == val[615].scene_id
    with pytest.raises(IndexError, match="616"):
        val[616]


def test_path_argument_and_registry(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    path = _write(tmp_path, small, "mini.npz")
    src = open_source(f"av1-mini:{path}")
    assert isinstance(src, Argoverse1Mini) and len(src) == 3
    assert src[1].scene_id == f"av1-mini-{int(small['scene_id'][1])}"
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        Argoverse1Mini(str(tmp_path / "nope.npz"))


def test_registry_opens_without_the_lane_graph_rebuild_when_asked(
    small: dict[str, np.ndarray], tmp_path: Path
) -> None:
    path = _write(tmp_path, small, "mini.npz")
    full = open_source(f"av1-mini:{path}")
    bare = open_source(f"av1-mini:{path}", lane_edges=False)
    ranged = open_source(f"av1-mini:{path}[1:]", lane_edges=False)
    assert full.lane_topology and not bare.lane_topology  # type: ignore[attr-defined]
    assert not ranged.source.lane_topology  # type: ignore[attr-defined]
    rebuilt, within = full[0].lane_edges, bare[0].lane_edges
    assert rebuilt["left"].shape[1] + rebuilt["right"].shape[1] > 0
    assert set(within) == {"successor", "predecessor"}  # the certain ones only
    # within-lane successors are a subset of the rebuilt ones
    pairs = {tuple(e) for e in rebuilt["successor"].T.tolist()}
    assert {tuple(e) for e in within["successor"].T.tolist()} <= pairs
    assert bare.cache_key() != full.cache_key()
    synthetic = open_source("synthetic:scenes=2", lane_edges=False)  # its graph is kept
    assert synthetic[0].lane_edges["left"].shape[1] > 0


def test_cache_key_tracks_the_file(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    path = _write(tmp_path, small, "mini.npz")
    key = Argoverse1Mini(str(path)).cache_key()
    json.dumps(key)
    assert key["kind"] == "av1-mini" and key["path"] == str(path.resolve())
    os.utime(path, ns=(1, 1))
    assert Argoverse1Mini(str(path)).cache_key() == key  # the bytes define the key
    data = bytearray(path.read_bytes())
    data[-30] ^= 0xFF  # same size, one byte changed, the old modification time restored
    path.write_bytes(bytes(data))
    os.utime(path, ns=(1, 1))
    assert Argoverse1Mini(str(path)).cache_key() != key
    assert (
        Argoverse1Mini(str(path), within_lane_edges=False).cache_key()["within_lane_edges"] is False
    )


def test_pickle_drops_loaded_arrays(val: Argoverse1Mini) -> None:
    clone = pickle.loads(pickle.dumps(val))
    assert clone._data is None
    assert clone[3].scene_id == val[3].scene_id


# --- bad input -------------------------------------------------------------------


def _error(path: Path, index: int) -> SceneError:
    with pytest.raises(SceneError) as info:
        Argoverse1Mini(str(path))[index]
    return info.value


def _assert_names(err: SceneError, field: str, scene_id: str, path: Path) -> None:
    assert err.field == field
    assert err.scene_id == scene_id
    text = str(err)
    assert field in text and scene_id in text and str(path.resolve()) in text


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_position(small: dict[str, np.ndarray], tmp_path: Path, value: float) -> None:
    arrays = {k: v.copy() for k, v in small.items()}
    a0 = int(arrays["agent_ptr"][1])
    arrays["agent_xy"][a0 + 1, 7, 0] = value  # scene 1, agent 1, step 7 (valid there)
    arrays["agent_valid"][a0 + 1, 7] = True
    path = _write(tmp_path, arrays)
    err = _error(path, 1)
    _assert_names(err, "positions", f"av1-bad-{int(small['scene_id'][1])}", path)
    assert "agent 1, step 7" in str(err)
    Argoverse1Mini(str(path))[0]  # the other scenes still load


def test_empty_scene(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    arrays = {k: v.copy() for k, v in small.items()}
    a0, a1 = int(arrays["agent_ptr"][1]), int(arrays["agent_ptr"][2])
    arrays["agent_xy"] = np.delete(arrays["agent_xy"], np.s_[a0:a1], axis=0)
    arrays["agent_valid"] = np.delete(arrays["agent_valid"], np.s_[a0:a1], axis=0)
    arrays["agent_ptr"][2:] -= a1 - a0
    path = _write(tmp_path, arrays)
    err = _error(path, 1)
    _assert_names(err, "positions", f"av1-bad-{int(small['scene_id'][1])}", path)
    assert "empty" in str(err)


def test_focal_unobserved_at_current_step(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    arrays = {k: v.copy() for k, v in small.items()}
    arrays["agent_valid"][int(arrays["agent_ptr"][2]), 19] = False  # focal of scene 2
    path = _write(tmp_path, arrays)
    err = _error(path, 2)
    _assert_names(err, "focal", f"av1-bad-{int(small['scene_id'][2])}", path)
    assert "step 19" in str(err)


def test_zero_lane_vector(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    arrays = {k: v.copy() for k, v in small.items()}
    arrays["lane_vec"][int(arrays["lane_ptr"][1]) + 4] = 0.0
    path = _write(tmp_path, arrays)
    err = _error(path, 1)
    _assert_names(err, "lane_vector", f"av1-bad-{int(small['scene_id'][1])}", path)
    assert "index 4" in str(err)


def test_truncated_file(val_path: Path, tmp_path: Path) -> None:
    data = val_path.read_bytes()
    path = tmp_path / "truncated.npz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SceneError) as info:
        src = Argoverse1Mini(str(path))
        len(src)
        src[0]
    _assert_names(info.value, "<file>", "av1-truncated", path)


def test_missing_array_and_bad_pointer(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    arrays = {k: v for k, v in small.items() if k != "lane_turn"}
    path = _write(tmp_path, arrays, "nolane.npz")
    _assert_names(_error(path, 0), "lane_turn", "av1-nolane", path)
    arrays = {k: v.copy() for k, v in small.items()}
    arrays["agent_ptr"][-1] += 1  # claims one agent more than the file holds
    path = _write(tmp_path, arrays, "ptr.npz")
    _assert_names(_error(path, 0), "agent_ptr", "av1-ptr", path)


def test_bad_scene_leaves_no_cache_entry(small: dict[str, np.ndarray], tmp_path: Path) -> None:
    from fokd_pyg.data.dataset import SceneGraphDataset

    arrays = {k: v.copy() for k, v in small.items()}
    arrays["lane_vec"][int(arrays["lane_ptr"][2])] = 0.0  # scene 2 of 3 is bad
    path = _write(tmp_path, arrays)
    root = tmp_path / "cache"
    with pytest.raises(SceneError, match="lane_vector"):
        SceneGraphDataset(Argoverse1Mini(str(path)), root, shard_size=1, progress=False)
    # only the (empty) flock file of the cache may remain: no shard, manifest or temp file
    assert [p for p in root.rglob("*") if p.is_file() and p.suffix != ".lock"] == []
    assert all(p.stat().st_size == 0 for p in root.rglob("*.lock"))
