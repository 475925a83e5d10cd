"""Tests for fokd_pyg/distill/teacher_cache.py: cached teacher == live teacher."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.distill.distiller import Distiller
from fokd_pyg.distill.teacher_cache import (
    TeacherAnnotated,
    build_teacher_cache,
    teacher_outputs_from_batch,
)
from fokd_pyg.nn.track_mlp import TrackMLP

TAPS = ["agent", "map", "fusion"]


@pytest.fixture()
def dataset(tmp_path: Path, scene_folder: Callable[..., str]) -> SceneGraphDataset:
    spec = scene_folder(tmp_path / "scenes", 10, agents=4)
    return SceneGraphDataset(open_source(spec), tmp_path / "cache", progress=False)


def _pair() -> tuple[TrackMLP, TrackMLP]:
    torch.manual_seed(0)
    return TrackMLP("lane", embed_dim=16), TrackMLP("proxy", embed_dim=16)


def test_cached_and_live_teacher_give_the_same_losses(dataset, tmp_path: Path) -> None:
    teacher, student = _pair()
    example = next(iter(DataLoader(dataset, batch_size=4)))
    distiller = Distiller.from_example(teacher, student, example, feature_taps=TAPS)
    key = {"teacher": "t", "data": "d"}
    cache = build_teacher_cache(teacher, dataset, TAPS, tmp_path / "t.pt", key, progress=False)
    annotated = TeacherAnnotated(dataset, cache)
    live_batch = next(iter(DataLoader(dataset, batch_size=5, shuffle=False)))
    cached_batch = next(iter(DataLoader(annotated, batch_size=5, shuffle=False)))
    distiller.train()
    gen = torch.Generator().manual_seed(7)
    torch.manual_seed(1)
    live = distiller(live_batch, 0, generator=gen)
    gen = torch.Generator().manual_seed(7)
    torch.manual_seed(1)
    cached = distiller(
        cached_batch, 0, teacher_outputs_from_batch(cached_batch, TAPS), generator=gen
    )
    assert set(live) == set(cached)
    for name, value in live.items():
        torch.testing.assert_close(cached[name], value, rtol=2e-3, atol=2e-3, msg=name)
    # the student's inputs are untouched by the annotation
    torch.testing.assert_close(cached_batch["agent"].x, live_batch["agent"].x)


def test_cache_is_reused_and_rebuilt_when_corrupt_or_stale(dataset, tmp_path: Path) -> None:
    teacher, _ = _pair()
    path = tmp_path / "t.pt"
    first = build_teacher_cache(teacher, dataset, TAPS, path, {"k": 1}, progress=False)
    assert first.fields["tap/agent"].dtype == torch.float16
    assert first.fields["mask/agent"].dtype == torch.bool
    assert len(first) == len(dataset)
    rows = first.rows(3)
    assert rows["out/loc"].shape == (dataset[3]["agent"].num_nodes, 6, 30, 2)
    mtime = path.stat().st_mtime_ns
    build_teacher_cache(teacher, dataset, TAPS, path, {"k": 1}, progress=False)
    assert path.stat().st_mtime_ns == mtime  # reused, not rebuilt
    with pytest.warns(UserWarning, match="stale"):
        build_teacher_cache(teacher, dataset, TAPS, path, {"k": 2}, progress=False)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.warns(UserWarning, match="unreadable"):
        rebuilt = build_teacher_cache(teacher, dataset, TAPS, path, {"k": 2}, progress=False)
    assert torch.equal(rebuilt.fields["tap/agent"], first.fields["tap/agent"])
    assert not list(tmp_path.glob("*.tmp"))


def test_per_scene_taps_cannot_be_cached(dataset, tmp_path: Path) -> None:
    class SceneTap(TrackMLP):
        def forward(self, data):  # type: ignore[no-untyped-def]
            out = super().forward(data)
            self.tap_map(torch.zeros(1, 16))
            return out

    teacher = SceneTap("none", embed_dim=16)
    with pytest.raises(ValueError, match="per-agent"):
        build_teacher_cache(teacher, dataset, ["map"], tmp_path / "x.pt", {}, progress=False)
