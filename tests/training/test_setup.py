"""Tests for fokd_pyg/training/setup.py: a model takes its timing from its data."""

from __future__ import annotations

from pathlib import Path

import pytest

from fokd_pyg.cli import main
from fokd_pyg.data.registry import open_source
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.training import TrainConfig
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.setup import check_timing, data_timing, with_data_timing

AV2_TOWN = "synthetic:scenes=3,timing=av2"


def test_the_timing_comes_from_the_data() -> None:
    assert data_timing(open_source("synthetic:scenes=2")) == (20, 30)
    assert data_timing(open_source(AV2_TOWN)) == (50, 60)
    config = with_data_timing(TrainConfig(data=AV2_TOWN, model_kwargs={"dropout": 0.0}))
    assert config.model_kwargs == {"dropout": 0.0, "historical_steps": 50, "future_steps": 60}
    same = with_data_timing(config)  # given and equal: kept
    assert same.model_kwargs == config.model_kwargs


def test_a_timing_the_data_does_not_have_is_refused_naming_both() -> None:
    config = TrainConfig(data=AV2_TOWN, model_kwargs={"future_steps": 30})
    with pytest.raises(UserError, match=r"future_steps=30 but data .* has 60 \(50 observed"):
        with_data_timing(config)
    model = build_backbone("track-mlp")
    with pytest.raises(UserError, match=r"ck.pt predicts 30 future steps from 20 .* 50 observed"):
        check_timing(model, open_source(AV2_TOWN), "ck.pt", AV2_TOWN)
    check_timing(model, open_source("synthetic:scenes=2"), "ck.pt", "synthetic")  # same: fine


def test_av2_timing_trains_with_the_defaults_and_eval_names_a_mismatch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["--epochs", "1", "--batch-size", "3", "--quiet", "--threads", "1",
              "--cache-dir", str(tmp_path / "cache"), "--preprocess-workers", "0"]  # fmt: skip
    for backbone in ("vectornet", "track-mlp"):
        out = tmp_path / backbone
        args = ["train", "--backbone", backbone, "--input", "map", "--data", AV2_TOWN]
        assert main([*args, "--out", str(out), *common]) == 0
    av1 = tmp_path / "av1"
    args = ["train", "--backbone", "track-mlp", "--data", "synthetic:scenes=3", "--out", str(av1)]
    assert main([*args, *common]) == 0
    capsys.readouterr()
    assert main(["eval", "--ckpt", str(av1 / "last.pt"), "--data", AV2_TOWN, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "predicts 30 future steps from 20 observed" in err[0]
    assert "50 observed + 60 future" in err[0]


class _Counting:
    """A synthetic source that counts the scenes read."""

    def __init__(self, scenes: int) -> None:
        self.inner = open_source(f"synthetic:scenes={scenes},seed=4")
        self.name, self.reads = "counting", 0

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, index: int):  # noqa: ANN204
        self.reads += 1
        return self.inner[index]

    def cache_key(self) -> dict:
        return {"counting": self.inner.cache_key()}


def test_a_limit_reads_builds_and_caches_only_those_scenes(tmp_path: Path) -> None:
    from fokd_pyg.data.source import FirstScenes
    from fokd_pyg.training.setup import load_dataset

    source = _Counting(12)
    config = TrainConfig(cache_dir=str(tmp_path))
    limited = load_dataset(source, config, limit=3, progress=False)
    assert len(limited) == 3 and source.reads == 3
    assert (
        limited[2]["agent"].num_nodes
        == load_dataset(FirstScenes(_Counting(12), 3), config, progress=False)[2]["agent"].num_nodes
    )
    assert len(load_dataset(source, config, limit=50, progress=False)) == 12  # all of them
    with pytest.raises(ValueError, match="count must be >= 1"):
        FirstScenes(source, 0)
    with pytest.raises(IndexError, match="out of range for 3 scenes"):
        FirstScenes(source, 3)[3]


def test_a_run_opens_the_lane_graph_only_for_a_backbone_that_reads_it(shared_data: Path) -> None:
    from fokd_pyg.training.setup import scenes_for

    path = shared_data / "argoverse1_mini" / "val.npz"
    if not path.is_file():
        pytest.skip(f"{path} not found: needs Argoverse 1 mini")
    spec = f"av1-mini:{path}[:2]"
    hivt = scenes_for(TrainConfig(backbone="hivt-64"), spec)
    lanegcn = scenes_for(TrainConfig(backbone="lanegcn"), spec)
    assert "left" not in hivt[0].lane_edges
    assert lanegcn[0].lane_edges["left"].shape[1] > 0


def test_a_lanegcn_run_builds_graphs_with_its_dilated_relations(tmp_path: Path) -> None:
    from fokd_pyg.training.setup import load_dataset

    def first(backbone: str, **model_kwargs: int):  # noqa: ANN202
        config = TrainConfig(backbone=backbone, cache_dir=str(tmp_path), model_kwargs=model_kwargs)
        return load_dataset("synthetic:scenes=2", config, progress=False)[0]

    assert ("lane", "successor_32", "lane") in first("lanegcn").edge_types
    fewer = first("lanegcn", num_scales=3).edge_types
    assert ("lane", "successor_4", "lane") in fewer
    assert ("lane", "successor_8", "lane") not in fewer
    assert ("lane", "successor_2", "lane") not in first("hivt-64").edge_types
