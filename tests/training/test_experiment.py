"""Tests for fokd_pyg/experiment.py: the teacher / mapless / FOKD comparison."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from fokd_pyg.training import TrainConfig, train
from fokd_pyg.training.checkpoint import load_checkpoint, save_checkpoint
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.experiment import (
    ABLATIONS,
    LAMBDA_GRID,
    VARIANTS,
    ablations_for,
    check_trained,
    compare,
    gap_closed,
    reusable_run,
    teacher_config,
    train_teachers,
    weights_tag,
)
from fokd_pyg.training.export import export_trained

VAL = "synthetic:scenes=6,seed=1000"


def _base(tmp_path: Path, **overrides: object) -> TrainConfig:
    config = TrainConfig(
        backbone="track-mlp",
        data="synthetic:scenes=12,seed=0",
        epochs=1,
        batch_size=6,
        cache_dir=str(tmp_path / "cache"),
        progress=False,
        threads=2,
    )
    return replace(config, **overrides)


def test_gap_closed_per_metric_and_none_without_gap() -> None:
    teacher = {"minFDE_6": 1.0, "MR_6": 0.2, "minADE_6": 1.5}
    mapless = {"minFDE_6": 2.0, "MR_6": 0.2, "minADE_6": 1.0}
    student = {"minFDE_6": 1.25, "MR_6": 0.1, "minADE_6": 1.2}
    closed = gap_closed(teacher, mapless, student)
    assert closed["minFDE_6"] == pytest.approx(0.75)
    assert closed["MR_6"] is None  # no gap
    assert closed["minADE_6"] is None  # the teacher is worse: nothing to close


def test_the_ablations_hold_the_lambda_grid_without_its_no_decay_cell() -> None:
    cells = {(f["lambda_fd"], f["lambda_od"]) for f in LAMBDA_GRID.values()}
    assert cells == {("1", "0.1"), ("1", "1"), ("10", "0.1"), ("10", "1")}
    assert set(LAMBDA_GRID) <= set(ABLATIONS) <= set(VARIANTS)
    # HiVT's schedules start at 10 and 1: that cell is "FOKD no-decay" and is left out
    hivt = ablations_for("hivt-64")
    assert "FOKD fd=10 od=1" not in hivt and "FOKD no-decay" in hivt
    assert len(hivt) == len(ABLATIONS) - 1
    # VectorNet's start elsewhere (lambda_fd 1, lambda_od 50): all four cells stay
    assert set(LAMBDA_GRID) <= set(ablations_for("vectornet"))


def test_weights_tag_names_only_settings_other_than_the_defaults() -> None:
    assert weights_tag(None) == weights_tag({"cache_teacher": True, "mode_kd": True}) == ""
    assert weights_tag({"lambda_od": "5,0.1@10"}) == "_lambda_od-5-0-1-10"
    assert weights_tag({"lambda_fd": "10", "mode_kd": False}) == "_lambda_fd-10_no-mode-kd"
    assert weights_tag({"tau": 1.0}) == "_tau-1-0"
    assert weights_tag({"mode_matching": "trajectory"}) == "_mode_matching-trajectory"
    assert weights_tag({"mode_matching": "winner"}) == "_mode_matching-winner"
    assert weights_tag({"mapless_teacher": True}) == "_mapless-teacher"
    assert weights_tag({"mode_matching": "index", "num_samples": 1}) == ""
    assert weights_tag({"num_samples": 8}) == "_num_samples-8"
    assert weights_tag({"init_from_teacher": False}) == ""
    assert weights_tag({"num_samples": 8, "init_from_teacher": True}) == (
        "_num_samples-8_init-from-teacher"
    )


def _interrupt_after_first_epoch(ckpt: Path) -> None:
    """Make ``ckpt`` look like a run stopped after its first epoch."""
    save_checkpoint(ckpt, {**load_checkpoint(ckpt), "epoch": 0})


def test_reusable_run_tells_finished_partial_and_different(tmp_path: Path) -> None:
    config = _base(tmp_path, out=str(tmp_path / "run"), epochs=2)
    assert reusable_run(tmp_path / "run", config) is None  # nothing there yet
    train(config)
    assert reusable_run(tmp_path / "run", config) == "finished"
    assert reusable_run(tmp_path / "run", replace(config, epochs=3)) is None  # other schedule
    assert reusable_run(tmp_path / "run", replace(config, lr=1e-3)) is None
    # paths, threads and logging do not define the run
    assert reusable_run(tmp_path / "run", replace(config, threads=1, progress=True)) == "finished"
    _interrupt_after_first_epoch(tmp_path / "run" / "last.pt")
    assert reusable_run(tmp_path / "run", config) == "partial"


def test_compare_reuses_finished_runs_and_resumes_interrupted_ones(tmp_path: Path) -> None:
    base = _base(tmp_path, epochs=2)
    first = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    assert set(first) == {"teacher", "mapless", "FOKD"}
    assert all(run["seconds"] > 0 for run in first.values())
    again = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    assert all(run["seconds"] == 0 for run in again.values())  # nothing retrained
    for name in first:
        assert again[name]["metrics"] == first[name]["metrics"]
    _interrupt_after_first_epoch(tmp_path / "runs" / "mapless" / "last.pt")
    resumed = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    assert {name for name, run in resumed.items() if run["seconds"] > 0} == {"mapless"}
    assert load_checkpoint(tmp_path / "runs" / "mapless" / "last.pt")["epoch"] == 1
    # a teacher checkpoint changed in place: its old student is not reused
    teacher = tmp_path / "runs" / "teacher" / "last.pt"
    save_checkpoint(teacher, {**load_checkpoint(teacher), "note": "retrained"})
    after = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    assert {name for name, run in after.items() if run["seconds"] > 0} == {"FOKD"}


def test_compare_with_more_modes_scores_them_at_k_6_and_at_their_k(tmp_path: Path) -> None:
    base = _base(tmp_path, num_modes=8)
    runs = compare(base, VAL, tmp_path / "runs", variants={}, log=lambda _: None)
    for run in runs.values():
        metrics = run["metrics"]
        assert {"minFDE_6", "MR_6", "minFDE_8", "MR_8"} <= set(metrics)
        assert metrics["minFDE_8"] <= metrics["minFDE_6"] + 1e-6  # more modes, no worse
    assert load_checkpoint(tmp_path / "runs" / "teacher" / "last.pt")["config"]["num_modes"] == 8


@pytest.mark.slow
def test_compare_with_two_jobs_matches_one_job(tmp_path: Path) -> None:
    base = _base(tmp_path, threads=1)
    one = compare(base, VAL, tmp_path / "one", log=lambda _: None)
    two = compare(base, VAL, tmp_path / "two", log=lambda _: None, jobs=2)
    for name in one:
        for key, value in one[name]["metrics"].items():
            assert two[name]["metrics"][key] == pytest.approx(value, rel=1e-4, abs=1e-5)


def test_compare_with_other_weights_keeps_both_students(tmp_path: Path) -> None:
    base = _base(tmp_path)
    default = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    weighted = compare(
        base, VAL, tmp_path / "runs", distill_options={"lambda_od": "5,0.1@10"}, log=lambda _: None
    )
    assert weighted["teacher"]["seconds"] == 0 and weighted["mapless"]["seconds"] == 0
    assert weighted["FOKD"]["seconds"] > 0
    assert Path(weighted["FOKD"]["ckpt"]).parent.name == "fokd_lambda_od-5-0-1-10"
    saved = load_checkpoint(weighted["FOKD"]["ckpt"])["config"]["distill"]
    assert saved["lambda_od"] == "5,0.1@10"
    # the student of the backbone's weights is still there, untouched
    again = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    assert again["FOKD"]["seconds"] == 0
    assert again["FOKD"]["metrics"] == default["FOKD"]["metrics"]
    # a student saved before the mode_kd option existed ran with its default: reused
    ckpt = load_checkpoint(default["FOKD"]["ckpt"])
    del ckpt["config"]["distill"]["mode_kd"]
    save_checkpoint(default["FOKD"]["ckpt"], ckpt)
    assert compare(base, VAL, tmp_path / "runs", log=lambda _: None)["FOKD"]["seconds"] == 0


def test_compare_with_a_longer_trained_teacher_shares_only_the_mapless_run(
    tmp_path: Path,
) -> None:
    base = _base(tmp_path)
    default = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    teacher = teacher_config(base, tmp_path / "runs", teacher_epochs=2)
    assert Path(teacher.out).name == "teacher-2ep" and teacher.epochs == 2
    assert teacher_config(base, tmp_path / "runs", 1).out == str(tmp_path / "runs" / "teacher")
    # teachers trained beforehand (as the benchmark does for all seeds) are reused
    assert train_teachers([teacher], log=lambda _: None)[teacher.out] > 0
    longer = compare(base, VAL, tmp_path / "runs", log=lambda _: None, teacher_epochs=2)
    assert longer["teacher"]["seconds"] == 0 and longer["mapless"]["seconds"] == 0
    assert load_checkpoint(longer["teacher"]["ckpt"])["epoch"] == 1  # two epochs
    assert Path(longer["FOKD"]["ckpt"]).parent.name == "fokd_teacher-2ep"
    distilled = load_checkpoint(longer["FOKD"]["ckpt"])["config"]
    assert distilled["distill"]["teacher"] == longer["teacher"]["ckpt"]
    assert distilled["epochs"] == 1  # the student keeps the base budget
    assert longer["mapless"]["metrics"] == default["mapless"]["metrics"]
    assert longer["teacher"]["metrics"] != default["teacher"]["metrics"]
    # the same-budget teacher and its student are untouched
    again = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    assert all(entry["seconds"] == 0 for entry in again.values())
    assert again["FOKD"]["metrics"] == default["FOKD"]["metrics"]


def test_the_self_distilled_control_distils_from_the_mapless_run(tmp_path: Path) -> None:
    base = _base(tmp_path)
    chosen = {"FOKD": {}, "self-distilled": VARIANTS["self-distilled"]}
    runs = compare(base, VAL, tmp_path / "runs", chosen, log=lambda _: None)
    assert set(runs) == {"teacher", "mapless", "FOKD", "self-distilled"}
    control = load_checkpoint(runs["self-distilled"]["ckpt"])["config"]["distill"]
    assert control["teacher"] == runs["mapless"]["ckpt"] and control["mapless_teacher"]
    fokd = load_checkpoint(runs["FOKD"]["ckpt"])["config"]["distill"]
    assert fokd["teacher"] == runs["teacher"]["ckpt"] and not fokd["mapless_teacher"]
    assert Path(runs["self-distilled"]["ckpt"]).parent.name == "self-distilled"
    assert runs["self-distilled"]["metrics"] != runs["FOKD"]["metrics"]
    assert set(runs["self-distilled"]["gap_closed"]) == set(runs["FOKD"]["gap_closed"])


def test_a_run_saved_before_a_config_field_existed_is_reused(tmp_path: Path) -> None:
    base = _base(tmp_path)
    train(teacher_config(base, tmp_path / "runs"))
    path = tmp_path / "runs" / "teacher" / "last.pt"
    ckpt = load_checkpoint(path)
    del ckpt["config"]["warmup_epochs"]  # as written before the warm-up option
    save_checkpoint(path, ckpt)
    assert reusable_run(path.parent, teacher_config(base, tmp_path / "runs")) == "finished"
    warmed = replace(base, warmup_epochs=1.0)
    assert reusable_run(path.parent, teacher_config(warmed, tmp_path / "runs")) is None


def test_compare_continues_from_exported_weights_of_its_teacher_and_mapless_runs(
    tmp_path: Path,
) -> None:
    base = _base(tmp_path)
    first = compare(base, VAL, tmp_path / "runs", log=lambda _: None)
    weights = {}
    for name in ("teacher", "mapless"):
        weights[name] = str(tmp_path / f"{name}.safetensors")
        export_trained(first[name]["ckpt"], weights[name])
    # the run folders are gone (another machine): the exports stand in for them
    chosen = {"self-distilled": VARIANTS["self-distilled"]}
    later = compare(base, VAL, tmp_path / "later", chosen, log=lambda _: None, trained=weights)
    assert not (tmp_path / "later" / "teacher").exists()
    assert not (tmp_path / "later" / "mapless").exists()
    for name in ("teacher", "mapless"):
        assert later[name]["ckpt"] == weights[name] and later[name]["seconds"] == 0
        assert later[name]["metrics"] == first[name]["metrics"]
        assert later[name]["train_seconds"] is None
    assert first["teacher"]["train_seconds"] > 0
    control = load_checkpoint(later["self-distilled"]["ckpt"])["config"]["distill"]
    assert control["teacher"] == weights["mapless"]
    # weights of another run are refused, naming the fields
    other = replace(base, seed=1)
    with pytest.raises(UserError, match=r"teacher weights .* differ in seed$"):
        compare(other, VAL, tmp_path / "x", log=lambda _: None, trained=weights)
    with pytest.raises(UserError, match="no such file"):
        check_trained(tmp_path / "none.safetensors", base, "teacher")


@pytest.mark.parametrize(
    ("backbone", "model_kwargs", "cached"),
    [
        ("hivt-64", {"embed_dim": 16, "num_global_layers": 1}, False),
        ("hivt-64", {"embed_dim": 16, "num_global_layers": 1}, True),
        ("densetnt", {"hidden_dim": 32}, True),
        ("lanegcn", {}, True),
    ],
)
def test_the_no_kd_control_is_the_mapless_run_weight_for_weight(
    tmp_path: Path, backbone: str, model_kwargs: dict, cached: bool
) -> None:
    """A student distilled with neither feature nor output KD trains exactly the mapless
    model of the same seed, with a live or a cached teacher: the distiller's set-up and
    the cache's build draw no random number that the student's dropout would see (HiVT
    has dropout), so the comparison's mapless run is also its no-KD control."""
    base = _base(tmp_path, backbone=backbone, model_kwargs=model_kwargs, epochs=2, batch_size=4)
    base = replace(base, data="synthetic:scenes=8,seed=0", threads=1)
    chosen = {"no KD": VARIANTS["no KD"]}
    options = {"cache_teacher": cached}
    runs = compare(base, VAL, tmp_path / "runs", chosen, options, log=lambda _: None)
    mapless = load_checkpoint(runs["mapless"]["ckpt"])["model"]
    control = load_checkpoint(runs["no KD"]["ckpt"])["model"]
    assert set(mapless) <= set(control)
    assert all(torch.equal(mapless[k], control[k]) for k in mapless)
    assert runs["no KD"]["metrics"] == runs["mapless"]["metrics"]
    assert bool(list(Path(base.cache_dir).glob("teacher/*.pt"))) == cached  # the cache was built
