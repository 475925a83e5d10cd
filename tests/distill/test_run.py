"""Tests for fokd_pyg/distill/run.py: distillation through the training loop, any backbone."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from fokd_pyg.checkpoint import load_checkpoint
from fokd_pyg.distill.run import DistillOptions, distill
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.train import TrainConfig, train


@pytest.mark.parametrize(
    ("backbone", "kwargs", "lambdas"),
    [
        ("track-mlp", {"embed_dim": 16}, (10.0, 1.0)),  # HiVT presets by default
        ("vectornet", {"embed_dim": 16}, (1.0, 50.0)),  # the paper's VectorNet weights
    ],
)
def test_distill_any_backbone(
    tmp_path: Path,
    scene_folder: Callable[..., str],
    backbone: str,
    kwargs: dict,
    lambdas: tuple[float, float],
) -> None:
    data = scene_folder(tmp_path / "scenes", 6, agents=3)
    base = TrainConfig(
        backbone=backbone,
        data=data,
        epochs=1,
        batch_size=3,
        cache_dir=str(tmp_path / "cache"),
        progress=False,
        model_kwargs=kwargs,
    )
    train(TrainConfig(**{**base.__dict__, "input": "map", "out": str(tmp_path / "t")}))
    options = DistillOptions(teacher=str(tmp_path / "t" / "last.pt"), cache_teacher=True)
    record = distill(TrainConfig(**{**base.__dict__, "out": str(tmp_path / "s")}), options)
    assert (record["train/lambda_fd"], record["train/lambda_od"]) == lambdas
    teacher = build_backbone(backbone, "map", **kwargs)
    taps = teacher.distill_taps
    assert {k for k in record if k.startswith("train/fkd/")} == {f"train/fkd/{t}" for t in taps}
    assert record["train/okd/reg"] > 0 and record["train/okd/cls"] >= 0
    ckpt = load_checkpoint(tmp_path / "s" / "last.pt")
    plain = build_backbone(backbone, "mapless", **kwargs).state_dict()
    assert {k: v.shape for k, v in ckpt["model"].items()} == {k: v.shape for k, v in plain.items()}
    log = [json.loads(x) for x in (tmp_path / "s" / "log.jsonl").read_text().splitlines()]
    assert len(log) == 1 and log[0]["train/loss"] == record["train/loss"]


def test_unknown_mode_matching_is_refused_when_the_options_are_made() -> None:
    with pytest.raises(ValueError, match="mode_matching must be one of"):
        DistillOptions(teacher="t.pt", output_kd=False, mode_matching="endpoint")
