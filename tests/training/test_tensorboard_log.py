"""Tests for fokd_pyg/training/tensorboard_log.py: epoch scalars as TensorBoard events."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from fokd_pyg.training.errors import UserError
from fokd_pyg.training.tensorboard_log import EpochBoard


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def test_the_finite_numbers_of_each_record_are_scalars_at_its_epoch(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    board = EpochBoard(tmp_path / "tb")
    assert not (tmp_path / "tb").exists()  # nothing on disk before the first epoch
    board.add({"epoch": 0, "lr": 0.5, "train/loss": 2.0, "seconds": 3, "note": "x"})
    board.add({"epoch": 1, "lr": 0.25, "train/loss": float("nan"), "flag": True})
    board.close()
    scalars = _scalars(tmp_path / "tb")
    assert set(scalars) == {"lr", "train/loss", "seconds"}
    assert scalars["lr"] == [(0, 0.5), (1, 0.25)]
    assert scalars["train/loss"] == [(0, 2.0)]  # the NaN is left out
    assert scalars["seconds"] == [(0, 3.0)]


def test_without_the_package_the_run_is_refused_naming_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails
    with pytest.raises(UserError, match=r"pip install 'fokd_pyg\[tensorboard\]'"):
        EpochBoard(tmp_path / "tb")
    assert not (tmp_path / "tb").exists()
