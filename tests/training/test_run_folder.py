"""Tests for fokd_pyg/training/run_folder.py on hand-written folders: run_differences, what
prepare does with a folder (fresh, occupied, overwrite, resume, checkpoints read from it)
and the folder lock."""

from __future__ import annotations

import os
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from fokd_pyg.training.checkpoint import save_checkpoint
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.errors import CheckpointError, RunConflict
from fokd_pyg.training.run_folder import RUN_FILES, claim, prepare, run_differences


def test_run_differences_name_each_run_defining_field_that_changed() -> None:
    saved = asdict(TrainConfig(lr=1e-3, epochs=10, out="a", threads=2))
    assert run_differences(saved, dict(saved)) == []
    wanted = {**saved, "lr": 2e-3, "seed": 3, "epochs": 20, "out": "b", "threads": 4}
    # epochs may change on resume; out and threads do not define the run
    assert run_differences(saved, wanted) == [
        "lr (saved 0.001, now 0.002)",
        "seed (saved 0, now 3)",
    ]


def test_run_differences_look_inside_the_distillation_settings() -> None:
    saved = asdict(TrainConfig(distill={"teacher": "a/last.pt", "teacher_sha1": "aa", "t": 1}))
    moved = {**saved, "distill": {"teacher": "b/last.pt", "teacher_sha1": "aa", "t": 1}}
    assert run_differences(saved, moved) == []  # the same teacher file, elsewhere
    changed = {**saved, "distill": {"teacher": "a/last.pt", "teacher_sha1": "bb", "t": 2}}
    assert run_differences(saved, changed) == [
        "distill.t (saved 1, now 2)",
        "distill.teacher_sha1 (saved 'aa', now 'bb': the teacher checkpoint changed)",
    ]
    assert run_differences(saved, {**saved, "distill": None}) == [
        f"distill (saved {saved['distill']!r}, now None)"
    ]


def _run(out: Path, **fields: object) -> TrainConfig:
    return TrainConfig(out=str(out), **fields)  # type: ignore[arg-type]


def test_a_fresh_folder_is_ready_and_an_occupied_one_refused(tmp_path: Path) -> None:
    config = _run(tmp_path)
    assert prepare(config) is None
    (tmp_path / "last.pt").write_bytes(b"a run")
    with pytest.raises(RunConflict, match=r"already holds a run .*last.pt.*--resume.*--overwrite"):
        prepare(config)
    with pytest.raises(RunConflict, match="give one"):
        prepare(config, resume=True, overwrite=True)


def test_overwrite_deletes_the_run_files_only(tmp_path: Path) -> None:
    for name in (*RUN_FILES, "notes.txt"):
        (tmp_path / name).write_text(name)
    assert prepare(_run(tmp_path), overwrite=True) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_a_checkpoint_read_from_the_folder_written_is_refused(tmp_path: Path) -> None:
    inside, outside = tmp_path / "out" / "teacher.pt", tmp_path / "teacher.pt"
    config = _run(tmp_path / "out")
    with pytest.raises(RunConflict, match=r"--init-from .*teacher.pt lies in --out"):
        prepare(config, reads={"init_from": str(inside)})
    assert prepare(config, reads={"teacher": str(outside), "init_from": None}) is None


def test_resume_returns_the_saved_run_or_names_what_differs(tmp_path: Path) -> None:
    config = _run(tmp_path, lr=1e-3)
    ckpt = {"config": asdict(config), "epoch": 4, "model": {}}
    save_checkpoint(tmp_path / "last.pt", ckpt)
    assert prepare(replace(config, epochs=99), resume=True)["epoch"] == 4
    with pytest.raises(RunConflict, match=r"is another run; it differs in lr \(saved 0.001"):
        prepare(replace(config, lr=5e-4), resume=True)
    save_checkpoint(tmp_path / "last.pt", {"model": {}})
    with pytest.raises(CheckpointError, match="last.pt is not a fokd run checkpoint"):
        prepare(config, resume=True)


def test_resume_without_a_checkpoint_names_it(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"checkpoint .*last.pt does not exist"):
        prepare(_run(tmp_path), resume=True)


def test_the_lock_refuses_a_second_holder_naming_the_first(tmp_path: Path) -> None:
    with claim(tmp_path):
        with pytest.raises(RunConflict, match=rf"is being trained by pid {os.getpid()}"):
            with claim(tmp_path):
                pass
    with claim(tmp_path):  # released
        pass
    assert (tmp_path / ".train.lock").read_text() == ""  # the holder's line is cleared
