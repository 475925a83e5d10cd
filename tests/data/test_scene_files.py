"""Tests for fokd_pyg/data/scene_files.py: npz round trip, atomic writes, bad files."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.scene_files import SceneFiles, load_scene, save_scene, write_scenes
from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.scene import SceneError


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    scene = SyntheticTown(scenes=2, seed=4)[1]
    back = load_scene(save_scene(tmp_path / "a.npz", scene))
    for name in ("positions", "valid", "agent_type", "lane_start", "lane_vector", "lane_id"):
        np.testing.assert_array_equal(getattr(back, name), getattr(scene, name))
    assert (back.scene_id, back.focal, back.av, back.historical_steps) == (
        scene.scene_id,
        scene.focal,
        scene.av,
        scene.historical_steps,
    )
    assert back.lane_edges.keys() == scene.lane_edges.keys()
    for rel, edges in scene.lane_edges.items():
        np.testing.assert_array_equal(back.lane_edges[rel], edges)
    assert back.source == str(tmp_path / "a.npz")
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]


def test_truncated_and_incomplete_files_name_the_file(tmp_path: Path) -> None:
    path = save_scene(tmp_path / "b.npz", SyntheticTown(scenes=1)[0])
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(SceneError, match="b.npz"):
        load_scene(path)
    np.savez(tmp_path / "c.npz", positions=np.zeros((1, 2, 2)))
    with pytest.raises(SceneError, match="'valid'"):
        load_scene(tmp_path / "c.npz")


def test_write_scenes_and_folder_source(tmp_path: Path) -> None:
    town = SyntheticTown(scenes=3, seed=2)
    paths = write_scenes(town, tmp_path / "out", progress=False)
    assert [p.name for p in paths] == ["000000.npz", "000001.npz", "000002.npz"]
    folder = SceneFiles(tmp_path / "out")
    assert len(folder) == 3 and folder[2].scene_id == town[2].scene_id
    key = folder.cache_key()
    save_scene(tmp_path / "out" / "000003.npz", town[0])
    assert SceneFiles(tmp_path / "out").cache_key() != key
    with pytest.raises(FileNotFoundError, match="no \\*.npz"):
        SceneFiles(tmp_path)


def test_cache_key_changes_with_a_same_size_edit_under_the_old_times(tmp_path: Path) -> None:
    paths = write_scenes(SyntheticTown(scenes=3, seed=2), tmp_path / "out", progress=False)
    path = paths[1]
    os.utime(path, ns=(5, 5))
    key = SceneFiles(tmp_path / "out").cache_key()
    size = path.stat().st_size
    scene = load_scene(path)
    save_scene(path, dataclasses.replace(scene, scene_id=scene.scene_id[:-1] + "9"))
    os.utime(path, ns=(5, 5))  # same size, new bytes, old times
    assert path.stat().st_size == size and load_scene(path).scene_id.endswith("9")
    assert SceneFiles(tmp_path / "out").cache_key()["files"] != key["files"]


def test_scored_agents_round_trip_and_reach_the_graph(tmp_path: Path) -> None:
    import numpy as np

    from fokd_pyg.data.registry import open_source
    from fokd_pyg.data.scene_files import load_scene, save_scene
    from fokd_pyg.graph import build_graph

    scene = open_source("synthetic:scenes=1,seed=2")[0]
    assert load_scene(save_scene(tmp_path / "a.npz", scene)).scored is None
    scored = np.zeros(scene.num_agents, bool)
    scored[[scene.focal, (scene.focal + 1) % scene.num_agents]] = True
    scene.scored = scored
    back = load_scene(save_scene(tmp_path / "b.npz", scene.validate()))
    assert back.scored is not None and back.scored.tolist() == scored.tolist()
    graph = build_graph(back)
    kept = graph["agent"].track_index.numpy()
    assert graph["agent"].is_scored.numpy().tolist() == scored[kept].tolist()
    scene.scored = scored.astype(np.int64)
    with pytest.raises(Exception, match="'scored': expected bool"):
        scene.validate()
