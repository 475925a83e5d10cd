"""Tests for fokd_pyg/distill/run.py: distillation through the training loop, any backbone."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from fokd_pyg.distill.run import DistillOptions, distill
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.training import TrainConfig, train
from fokd_pyg.training.checkpoint import load_checkpoint
from fokd_pyg.training.experiment import VARIANTS


def _train_teacher(
    tmp_path: Path, scene_folder: Callable[..., str], backbone: str, kwargs: dict, **config: Any
) -> TrainConfig:
    """Train a one-epoch map-based teacher into ``tmp_path/t``; the config it shares."""
    base = TrainConfig(
        backbone=backbone,
        data=scene_folder(tmp_path / "scenes", 6, agents=3),
        epochs=1,
        batch_size=3,
        cache_dir=str(tmp_path / "cache"),
        progress=False,
        model_kwargs=kwargs,
        **config,
    )
    train(TrainConfig(**{**base.__dict__, "input": "map", "out": str(tmp_path / "t")}))
    return base


@pytest.mark.parametrize(
    ("backbone", "kwargs", "lambdas"),
    [
        ("track-mlp", {"embed_dim": 16}, (10.0, 1.0)),  # TrackMLP declares the HiVT weights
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
    base = _train_teacher(tmp_path, scene_folder, backbone, kwargs)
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


def test_a_student_started_from_its_teacher_records_it_and_trains_from_there(
    tmp_path: Path, scene_folder: Callable[..., str]
) -> None:
    # lr 0: the student must end exactly where it started
    base = _train_teacher(tmp_path, scene_folder, "vectornet", {"embed_dim": 16}, lr=0.0)
    teacher = load_checkpoint(tmp_path / "t" / "last.pt")["model"]
    for init, out in ((True, "s_init"), (False, "s_scratch")):
        options = DistillOptions(teacher=str(tmp_path / "t" / "last.pt"), init_from_teacher=init)
        distill(TrainConfig(**{**base.__dict__, "out": str(tmp_path / out)}), options)
        ckpt = load_checkpoint(tmp_path / out / "last.pt")
        assert ckpt["config"]["distill"]["init_from_teacher"] is init
        student = ckpt["model"]
        key = "decoder.context.0.weight"
        assert torch.equal(student[key], teacher[key]) is init
        # the student's own second branch is never the teacher's
        own, theirs = "global_graph.lin_k_agent_map.weight", "global_graph.lin_k.weight"
        assert not torch.equal(student[own], teacher[theirs])


def test_without_either_kd_term_the_student_trains_on_its_prediction_loss_alone(
    tmp_path: Path, scene_folder: Callable[..., str]
) -> None:
    """The ``no KD`` control of ``--init-from-teacher`` (experiment.VARIANTS)."""
    base = _train_teacher(tmp_path, scene_folder, "vectornet", {"embed_dim": 16})
    options = DistillOptions(
        teacher=str(tmp_path / "t" / "last.pt"),
        cache_teacher=True,
        init_from_teacher=True,
        **VARIANTS["no KD"],
    )
    record = distill(TrainConfig(**{**base.__dict__, "out": str(tmp_path / "s")}), options)
    assert record["train/fkd"] == 0 and record["train/okd"] == 0
    assert record["train/loss"] == pytest.approx(record["train/pred"])
    assert not any(k.startswith(("train/fkd/", "train/okd/")) for k in record)


def test_distill_refuses_init_from_and_points_to_init_from_teacher(tmp_path: Path) -> None:
    config = TrainConfig(backbone="vectornet", out=str(tmp_path / "s"), init_from="m.pt")
    with pytest.raises(ValueError, match="init-from-teacher"):
        distill(config, DistillOptions(teacher=str(tmp_path / "t.pt")))


def test_unknown_mode_matching_is_refused_when_the_options_are_made() -> None:
    with pytest.raises(ValueError, match="mode_matching must be one of"):
        DistillOptions(teacher="t.pt", output_kd=False, mode_matching="endpoint")
