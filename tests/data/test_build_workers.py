"""Tests for fokd_pyg/data/build_workers.py: a build worker's start-up, its shard, and
its end when the run is gone (parallel builds end to end: test_dataset.py)."""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import pytest
import torch

from fokd_pyg.data.build_workers import build_shard, scene_error, usable_cpus
from fokd_pyg.data.shard_codec import decode_shard
from fokd_pyg.data.source import validates_scenes
from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.graph import build_graph
from fokd_pyg.scene import Scene, SceneError


def test_a_build_worker_ends_when_its_run_is_gone(tmp_path: Path) -> None:
    import subprocess
    import sys

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    script = (
        "import time\n"
        "from fokd_pyg.data.build_workers import exit_with_parent\n"
        f"exit_with_parent({int(gone.stdout)}, interval=0.05)\n"
        "time.sleep(30)\n"
    )
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert result.returncode == 3 and time.perf_counter() - start < 25


def test_a_shard_holds_its_scenes_graphs_and_its_entry_names_the_bytes(tmp_path: Path) -> None:
    import hashlib

    town = SyntheticTown(scenes=5, seed=2)
    seen: list[int] = []
    entry = build_shard(
        town, {}, tmp_path, "t", {"start": 1, "count": 3, "file": "s.pt"}, lambda: seen.append(1)
    )
    payload = (tmp_path / "s.pt").read_bytes()
    assert entry["bytes"] == len(payload) and entry["sha1"] == hashlib.sha1(payload).hexdigest()
    assert len(seen) == 3 and not list(tmp_path.glob("*.tmp"))
    graphs = decode_shard(torch.load(tmp_path / "s.pt", weights_only=True))
    assert len(graphs) == 3
    want = build_graph(town[2])
    assert torch.equal(graphs[1]["agent"].x, want["agent"].x)


def test_a_scene_error_crosses_the_process_boundary_in_parts() -> None:
    exc = scene_error("scene-7", "positions", "bad positions", "a.csv")
    again = pickle.loads(pickle.dumps((exc.scene_id, exc.field, str(exc), exc.source)))
    assert (exc.scene_id, exc.field, exc.source) == ("scene-7", "positions", "a.csv")
    assert again[2] == "bad positions" and usable_cpus() >= 1


class _Unchecked:
    """A source of one fixed scene that may or may not say it validated it."""

    name = "unchecked"

    def __init__(self, scene: Scene, says_validated: bool) -> None:
        self.scene = scene
        if says_validated:
            self.validates_scenes = True

    def __len__(self) -> int:
        return 1

    def __getitem__(self, index: int) -> Scene:
        return self.scene

    def cache_key(self) -> dict[str, str]:
        return {"source": self.name}


def test_a_shard_validates_scenes_once_unless_its_source_did(tmp_path: Path) -> None:
    scene = SyntheticTown(scenes=1, seed=3)[0]
    scene.positions[scene.focal, 0, 0] = float("nan")
    scene.valid[scene.focal, 0] = True  # an observed non-finite position
    shard = {"start": 0, "count": 1, "file": "s.pt"}
    with pytest.raises(SceneError, match="'positions': non-finite value"):
        build_shard(_Unchecked(scene, says_validated=False), {}, tmp_path, "t", shard)
    # A source that says it validated is trusted: the builder does not check again
    # (every built-in source validates in __getitem__, so each scene is checked once).
    calls: list[int] = []
    original = Scene.validate

    def counting(self: Scene) -> Scene:
        calls.append(1)
        return original(self)

    good = SyntheticTown(scenes=1, seed=3)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Scene, "validate", counting)
        build_shard(good, {}, tmp_path, "t", shard)
        assert validates_scenes(good) and len(calls) == 1  # in the source, not again
        build_shard(_Unchecked(good[0], says_validated=False), {}, tmp_path, "u", shard)
        assert len(calls) == 3  # the source read (1) and the builder's check (1)
