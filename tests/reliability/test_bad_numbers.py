"""C: bad numbers stop the run: a NaN loss, far-off coordinates, a corrupted teacher cache."""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.scene_files import load_scene, save_scene
from fokd_pyg.distill.teacher_cache import build_teacher_cache
from fokd_pyg.nn.track_mlp import TrackMLP
from fokd_pyg.scene import MAX_EXTENT_M, SceneError
from fokd_pyg.training.objective import PredictionObjective


def test_a_nan_loss_stops_the_run_naming_the_scenes_and_keeps_the_last_checkpoint(
    tmp_path: Path, fast: list[str], fokd, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = PredictionObjective.forward

    def nan_in_epoch_2(self, batch, epoch=0):  # type: ignore[no-untyped-def]
        losses = real(self, batch, epoch)
        if epoch == 1:
            losses["loss"] = losses["loss"] * float("nan")
        return losses

    monkeypatch.setattr(PredictionObjective, "forward", nan_in_epoch_2)
    run = tmp_path / "run"
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run, "--epochs", "3"]
    err = fokd(*argv).error()
    assert "epoch 2, step 1" in err and "loss nan" in err
    # the scenes of that batch, by id (the scene folder names them r0..r5)
    named = [s for s in (f"r{i}" for i in range(6)) if s in err.split("on scenes ")[1]]
    assert len(named) == 4  # batch size 4
    assert "last.pt keeps epoch 1" in err
    ckpt = torch.load(run / "last.pt")
    assert ckpt["epoch"] == 0 and all(torch.isfinite(v).all() for v in ckpt["model"].values())
    assert [json.loads(x)["epoch"] for x in (run / "log.jsonl").read_text().splitlines()] == [0]


def _far_scene(tmp_path: Path, scene_folder: Callable[..., str], where: str) -> str:
    spec = scene_folder(tmp_path / "far", 3, agents=3)
    path = sorted((tmp_path / "far").glob("*.npz"))[1]
    scene = load_scene(path)
    if where == "positions":
        scene.positions[2, 5] = scene.positions[0, scene.historical_steps - 1] + [
            MAX_EXTENT_M + 5,
            0,
        ]
    else:
        scene.lane_start[4] = scene.positions[0, scene.historical_steps - 1] + [0, 2 * MAX_EXTENT_M]
    save_scene(path, scene)
    return spec


@pytest.mark.parametrize("where", ["positions", "lane_start"])
def test_a_coordinate_beyond_10_km_of_the_origin_is_refused_naming_field_and_scene(
    tmp_path: Path, scene_folder: Callable[..., str], fokd, where: str
) -> None:
    spec = _far_scene(tmp_path, scene_folder, where)
    with pytest.raises(SceneError, match=f"scene 'r1'.*field '{where}'.*10000 m"):
        open_source(spec)[1]
    cache = ["--cache-dir", tmp_path / "cache", "--preprocess-workers", "0", "--quiet"]
    argv = ["train", "--backbone", "track-mlp", "--data", spec, *cache, "--out", tmp_path / "r"]
    line = fokd(*argv).error()
    assert "scene 'r1'" in line and f"field '{where}'" in line and "0001.npz" in line


@pytest.mark.parametrize("where", ["positions", "lane_start"])
def test_a_float32_coordinate_of_3e38_is_refused_with_its_distance_and_no_warning(
    tmp_path: Path, scene_folder: Callable[..., str], where: str
) -> None:
    spec = scene_folder(tmp_path / "far", 3, agents=3)
    path = sorted((tmp_path / "far").glob("*.npz"))[1]
    scene = load_scene(path)
    if where == "positions":
        scene.positions[2, 5] = [3e38, 0]
    else:
        scene.lane_start[4] = [0, -3e38]
    assert getattr(scene, where).dtype == np.float32
    save_scene(path, scene)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's overflow RuntimeWarning included
        with pytest.raises(SceneError) as info:
            open_source(spec)[1]
    message = str(info.value)
    assert "scene 'r1'" in message and f"field '{where}'" in message and "0001.npz" in message
    assert " 3e+38 m from the scene origin" in message


def test_a_scene_just_inside_the_bound_passes(
    tmp_path: Path, scene_folder: Callable[..., str]
) -> None:
    spec = scene_folder(tmp_path / "near", 1, agents=2)
    path = next((tmp_path / "near").glob("*.npz"))
    scene = load_scene(path)
    scene.positions[1, 0] = scene.positions[0, scene.historical_steps - 1] + [MAX_EXTENT_M - 1, 0]
    save_scene(path, scene)
    assert open_source(spec)[0].scene_id == "r0"


@pytest.fixture()
def cache_inputs(tmp_path: Path, scene_folder: Callable[..., str]):  # type: ignore[no-untyped-def]
    spec = scene_folder(tmp_path / "scenes", 5, agents=3)
    dataset = SceneGraphDataset(open_source(spec), tmp_path / "graphs", progress=False)
    torch.manual_seed(0)
    return TrackMLP("map", embed_dim=8), dataset, ["agent", "map"], tmp_path / "teacher.pt"


def _corrupt(path: Path, keep_checksum: bool) -> None:
    """Put a NaN into the cached teacher outputs (checksum left as it was, or redone)."""
    from fokd_pyg.distill.teacher_cache import tensors_digest

    raw = torch.load(path, weights_only=True)
    raw["fields"]["out/loc"][0, 0, 0, 0] = float("nan")
    if not keep_checksum:
        raw["sha256"] = tensors_digest(raw["fields"], raw["ptr"])
    torch.save(raw, path)


@pytest.mark.parametrize(
    ("keep_checksum", "warning"),
    [(True, "fails its checksum"), (False, "NaN or infinite")],
)
def test_a_nan_corrupted_teacher_cache_is_rebuilt_with_a_warning(
    cache_inputs, keep_checksum: bool, warning: str
) -> None:
    teacher, dataset, taps, path = cache_inputs
    key = {"teacher": "t"}
    first = build_teacher_cache(teacher, dataset, taps, path, key, progress=False)
    clean = hashlib.sha256(path.read_bytes()).hexdigest()
    _corrupt(path, keep_checksum)
    with pytest.warns(UserWarning, match=f"teacher cache {path}.*{warning}.*rebuilding"):
        rebuilt = build_teacher_cache(teacher, dataset, taps, path, key, progress=False)
    assert torch.isfinite(rebuilt.fields["out/loc"]).all()
    assert torch.equal(rebuilt.fields["out/loc"], first.fields["out/loc"])
    assert hashlib.sha256(path.read_bytes()).hexdigest() == clean


def test_a_teacher_with_nan_outputs_is_refused_naming_the_scenes(cache_inputs) -> None:
    teacher, dataset, taps, path = cache_inputs
    with torch.no_grad():
        next(teacher.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match=r"NaN or infinite on scenes r0, r1"):
        build_teacher_cache(teacher, dataset, taps, path, {}, progress=False)
    assert not path.exists()


def test_the_cache_checksum_covers_every_tensor() -> None:
    from fokd_pyg.distill.teacher_cache import tensors_digest

    fields = {"a": torch.zeros(3, dtype=torch.float16), "m": torch.ones(3, dtype=torch.bool)}
    ptr = torch.tensor([0, 3])
    base = tensors_digest(fields, ptr)
    assert tensors_digest({**fields, "m": torch.zeros(3, dtype=torch.bool)}, ptr) != base
    assert tensors_digest(fields, torch.tensor([0, 2])) != base
    assert tensors_digest({**fields, "a": fields["a"].float()}, ptr) != base
    assert tensors_digest(dict(reversed(fields.items())), ptr) == base
