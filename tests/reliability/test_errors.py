"""E: errors for people: one line and status 2 (1 for an unwritable file), the traceback
only with --debug, and logs a kill cannot split."""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

import fokd_pyg.files
import fokd_pyg.training.checkpoint
import fokd_pyg.training.loop as loop
from fokd_pyg.cli import main


def test_a_user_error_is_one_line_and_debug_shows_the_traceback(
    tmp_path: Path, fast: list[str], fokd
) -> None:
    argv = ["train", "--backbone", "hivt-65", *fast, "--out", tmp_path / "r"]
    assert fokd(*argv).error() == (
        "fokd: error: unknown backbone 'hivt-65'; choose from "
        + ", ".join(__import__("fokd_pyg.nn.registry").nn.registry.BACKBONES)
        + "\n"
    )
    for debug in (["--debug", *argv], [*argv, "--debug"]):
        with pytest.raises(ValueError, match="unknown backbone 'hivt-65'"):
            main([str(a) for a in debug])


def test_a_bug_outside_the_library_keeps_its_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fokd
) -> None:
    def broken(source, limit=None, progress=True):  # type: ignore[no-untyped-def]
        return int("not a number")  # a ValueError raised outside fokd_pyg

    monkeypatch.setattr("fokd_pyg.data.stats.scene_stats", broken)
    with pytest.raises(ValueError, match="invalid literal"):
        fokd("data", "stats", "synthetic:scenes=2", "--quiet")


def test_a_full_disk_names_the_file_and_keeps_the_last_checkpoint(
    tmp_path: Path, fast: list[str], fokd, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run]
    real = os.replace
    calls = []

    def full_at_epoch_2(src, dst):  # type: ignore[no-untyped-def]
        if str(dst).endswith("last.pt"):
            calls.append(dst)
            if len(calls) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(fokd_pyg.files.os, "replace", full_at_epoch_2)
    result = fokd(*argv, "--epochs", "2")
    assert result.status == 1 and result.err.count("\n") == 1
    assert (
        result.err == f"fokd: error: cannot write {run / 'last.pt'}: no space left on the device\n"
    )
    assert torch.load(run / "last.pt")["epoch"] == 0
    assert not list(run.glob(".*.tmp"))


_ZIP_WRITER_FAILURE = "[enforce fail at inline_container.cc:672] . unexpected pos 123 vs 456"


def test_a_failure_inside_torch_save_names_the_file_and_keeps_the_last_checkpoint(
    tmp_path: Path, fast: list[str], fokd: Callable[..., Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    real = torch.save

    def zip_writer_fails_at_epoch_2(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        if isinstance(obj, dict) and "optimizer" in obj and obj["epoch"] == 1:  # last.pt
            f.write(b"PK\x03\x04 half a zip")  # a disk fills up mid-write
            raise RuntimeError(_ZIP_WRITER_FAILURE)
        real(obj, f, *args, **kwargs)

    monkeypatch.setattr(fokd_pyg.training.checkpoint.torch, "save", zip_writer_fails_at_epoch_2)
    result = fokd("train", "--backbone", "track-mlp", *fast, "--out", run, "--epochs", "2")
    assert result.status == 1 and result.err.count("\n") == 1, result.err
    assert result.err == f"fokd: error: cannot write {run / 'last.pt'}: {_ZIP_WRITER_FAILURE}\n"
    assert torch.load(run / "last.pt")["epoch"] == 0
    assert not list(run.glob(".*.tmp"))


def _folder(tmp_path: Path) -> Path:
    folder = tmp_path / "plots"
    folder.mkdir()
    return folder


def _folder_error(folder: Path) -> str:
    return (
        f"fokd: error: plot output {folder} is a folder; give a file name such as "
        f"{folder}/plot.png\n"
    )


def test_plot_scene_into_a_folder_is_one_line_naming_it(
    tmp_path: Path, data: str, fokd: Callable[..., Any]
) -> None:
    folder = _folder(tmp_path)
    assert fokd("plot", "scene", data, "--out", folder).error() == _folder_error(folder)
    assert not list(folder.iterdir())


def test_plot_predictions_into_a_folder_is_refused_before_any_checkpoint_is_read(
    tmp_path: Path, data: str, fokd: Callable[..., Any]
) -> None:
    folder = _folder(tmp_path)
    missing = tmp_path / "no-run" / "last.pt"  # reading it would fail with another error
    argv = ["plot", "predictions", data, "--ckpt", missing, "--out", folder]
    assert fokd(*argv).error() == _folder_error(folder)
    assert not list(folder.iterdir())


def test_an_unwritable_out_names_the_file(tmp_path: Path, fast: list[str], fokd) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = fokd("train", "--backbone", "track-mlp", *fast, "--out", blocker / "run")
    assert result.status == 1 and result.err.count("\n") == 1
    assert result.err.startswith(f"fokd: error: cannot write {blocker / 'run' / '.train.lock'}")
    assert not (tmp_path / "cache").exists()


class _Killed(BaseException):
    """Stands in for a kill between the checkpoint and the logs."""


def test_a_kill_between_checkpoint_and_log_leaves_no_split_or_doubled_line(
    tmp_path: Path, fast: list[str], monkeypatch: pytest.MonkeyPatch, fokd
) -> None:
    run = tmp_path / "run"
    real = loop.write_logs
    calls = []

    def killed_at_epoch_2(out, log):  # type: ignore[no-untyped-def]
        calls.append(len(log))
        if len(calls) == 2:
            raise _Killed
        real(out, log)

    monkeypatch.setattr(loop, "write_logs", killed_at_epoch_2)
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run, "--epochs", "3"]
    with pytest.raises(_Killed):
        main([str(a) for a in argv])
    lines = (run / "log.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [0]  # lags, never split
    assert torch.load(run / "last.pt")["epoch"] == 1
    monkeypatch.setattr(loop, "write_logs", real)
    assert fokd(*argv, "--resume").status == 0
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [0, 1, 2]
    assert log == torch.load(run / "last.pt")["log"]
    assert len((run / "log.csv").read_text().splitlines()) == 1 + 3
