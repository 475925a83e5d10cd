"""D: arguments are checked before any work (no dataset built); values that used to be
accepted silently are refused with one clear error."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch


def _train(tmp_path: Path, data: str, *flags: object) -> list[object]:
    """A ``fokd train`` call whose cache folder must stay absent when it is refused."""
    return [
        "train", "--backbone", "track-mlp", "--data", data, "--quiet",
        "--cache-dir", tmp_path / "untouched", "--out", tmp_path / "run", *flags,
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--epochs", "-1"], "--epochs: value must be a positive integer, got -1"),
        (["--epochs", "0"], "--epochs: value must be a positive integer, got 0"),
        (["--epochs", "inf"], "--epochs: expected an integer, got 'inf'"),
        (["--epochs", "2.5"], "--epochs: expected an integer, got '2.5'"),
        (["--limit", "0"], "--limit: value must be a positive integer"),
        (["--val-limit", "-3"], "--val-limit: value must be a positive integer"),
        (["--num-modes", "0"], "--num-modes: value must be a positive integer"),
        (["--batch-size", "0"], "--batch-size: value must be a positive integer"),
        (["--lr", "nan"], "--lr: value must be a finite number >= 0, got nan"),
        (["--lr=-1e-3"], "--lr: value must be a finite number >= 0, got -0.001"),
        (["--seed", "-1"], "--seed: value must be an integer >= 0"),
        (["--model-kwargs", "{dropout: 0}"], "--model-kwargs: not JSON"),
        (["--input", "lanes"], "--input: value must be one of ('map', 'mapless')"),
    ],
)
def test_bad_numbers_in_flags_are_refused_by_the_parser(
    tmp_path: Path, data: str, fokd, flags: list[str], message: str
) -> None:
    assert message in fokd(*_train(tmp_path, data, *flags)).usage_error()
    assert not (tmp_path / "untouched").exists()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("10,0.1@inf", "'inf' in '10,0.1@inf' is not an integer epoch >= 0"),
        ("10,0.1@nan", "'nan' in '10,0.1@nan' is not an integer epoch >= 0"),
        ("10,0.1@2.5", "'2.5' in '10,0.1@2.5' is not an integer epoch >= 0"),
        ("", "must be a schedule such as '10,0.1@10', got ''"),
        ("10,nan@3", "'nan' in '10,nan@3' is not a finite number >= 0"),
        ("10,0.1@5,0.01@5", "milestones must be strictly increasing"),
    ],
)
def test_bad_schedules_are_one_clear_error(
    tmp_path: Path, teacher: Path, fokd, spec: str, message: str
) -> None:
    argv = ["distill", "--teacher", teacher, "--out", tmp_path / "s", "--quiet"]
    err = fokd(*argv, "--cache-dir", tmp_path / "untouched", "--lambda-fd", spec).usage_error()
    assert "--lambda-fd" in err and message in err
    assert not (tmp_path / "untouched").exists()


def test_scene_counts_of_commands_are_positive(tmp_path: Path, fokd) -> None:
    synth = ["data", "synth", "--out", tmp_path / "t", "--scenes", "0"]
    assert "--scenes: value must be a positive integer" in fokd(*synth).usage_error()
    demo = ["demo", "--out", tmp_path / "d", "--scenes", "-5"]
    assert "--scenes: value must be a positive integer" in fokd(*demo).usage_error()
    assert not (tmp_path / "t").exists() and not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--backbone", "hivt-65"], "unknown backbone 'hivt-65'; choose from hivt-64"),
        (["--data", "synthetic:sed=1"], "unknown parameter sed; synthetic takes scenes, seed"),
        (["--val-data", "synthetic:scene=4"], "val_data 'synthetic:scene=4': unknown parameter"),
        (["--data", "kitti:x"], "unknown data source 'kitti:x'; kinds: synthetic"),
        (["--data", "av1-csv:"], "av1-csv scenes have no lane nodes, which a map model reads"),
        (["--data", "av1-csv:some/dir"], "data 'av1-csv:some/dir': av1-csv scenes have no lane"),
    ],
)
def test_names_are_checked_before_any_dataset_is_built(
    tmp_path: Path, data: str, fokd, flags: list[str], message: str
) -> None:
    err = fokd(*_train(tmp_path, data, *flags)).error()
    assert message in err
    assert not (tmp_path / "untouched").exists() and not (tmp_path / "run").exists()


def test_a_mapless_model_may_read_a_source_without_lanes(tmp_path: Path, data: str, fokd) -> None:
    argv = _train(tmp_path, data, "--input", "mapless", "--data", f"av1-csv:{tmp_path / 'no'}")
    err = fokd(*argv).error()  # past the lane check: the folder is what is missing
    assert "Argoverse 1 CSV path not found" in err


def test_distill_takes_backbone_modes_and_data_from_the_teacher(
    tmp_path: Path, teacher: Path, data: str, fokd
) -> None:
    argv = ["distill", "--teacher", teacher, "--out", tmp_path / "s", "--quiet", "--epochs", "1"]
    argv += ["--preprocess-workers", "0", "--cache-dir", tmp_path / "cache"]
    result = fokd(*argv)
    assert result.status == 0, result.err
    saved = torch.load(tmp_path / "s" / "last.pt")["config"]
    assert (saved["backbone"], saved["num_modes"], saved["data"]) == ("track-mlp", 6, data)
    timing = {"historical_steps": 20, "future_steps": 30}  # recorded from the data
    assert saved["model_kwargs"] == {"embed_dim": 8, **timing} and saved["input"] == "mapless"


def test_distill_with_a_map_teacher_on_a_source_without_lanes_is_refused_before_any_work(
    tmp_path: Path, teacher: Path, fokd: Callable[..., Any]
) -> None:
    spec = f"av1-csv:{tmp_path / 'csv'}"
    argv = ["distill", "--teacher", teacher, "--data", spec, "--out", tmp_path / "s", "--quiet"]
    err = fokd(*argv, "--cache-dir", tmp_path / "untouched").error()
    assert f"data '{spec}': av1-csv scenes have no lane nodes, which a map model reads" in err
    assert not (tmp_path / "untouched").exists() and not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--backbone", "vectornet"], ("--backbone vectornet differs", "backbone track-mlp;")),
        (["--num-modes", "3"], ("--num-modes 3 differs", "num_modes 6;")),
    ],
)
def test_distill_refuses_a_student_that_is_not_the_teachers_architecture(
    tmp_path: Path, teacher: Path, fokd, flags: list[str], message: tuple[str, str]
) -> None:
    argv = ["distill", "--teacher", teacher, "--out", tmp_path / "s", "--quiet", *flags]
    err = fokd(*argv, "--cache-dir", tmp_path / "untouched").error()
    mine, theirs = message
    assert mine in err and f"teacher {teacher}'s {theirs}" in err
    assert not (tmp_path / "untouched").exists()


def test_eval_on_no_scenes_is_an_error_not_a_table_of_nan(
    tmp_path: Path, teacher: Path, fokd
) -> None:
    argv = ["eval", "--ckpt", teacher, "--data", "synthetic:scenes=0", "--quiet"]
    err = fokd(*argv, "--cache-dir", tmp_path / "untouched").error()
    assert "--data 'synthetic:scenes=0' has no scenes" in err
    assert not (tmp_path / "untouched").exists()


def test_training_on_no_scenes_is_refused_and_leaves_no_run_folder(
    tmp_path: Path, fokd: Callable[..., Any]
) -> None:
    err = fokd(*_train(tmp_path, "synthetic:scenes=0")).error()
    assert "data 'synthetic:scenes=0' has no scenes" in err
    assert not (tmp_path / "run").exists() and not (tmp_path / "untouched").exists()


def test_eval_of_a_map_model_on_a_source_without_lanes_is_refused(
    tmp_path: Path, teacher: Path, fokd
) -> None:
    err = fokd("eval", "--ckpt", teacher, "--data", f"av1-csv:{tmp_path}", "--quiet").error()
    assert "no lane nodes" in err


def test_an_empty_validation_source_is_refused_before_any_graph_is_built(
    tmp_path: Path, data: str, fokd
) -> None:
    err = fokd(*_train(tmp_path, data, "--val-data", "synthetic:scenes=0")).error()
    assert "val_data 'synthetic:scenes=0' has no scenes" in err
    assert not (tmp_path / "untouched").exists()
