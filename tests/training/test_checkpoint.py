"""Tests for fokd_pyg/training/checkpoint.py: atomic weights-only writes, corrupt files,
RNG round trips."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from fokd_pyg.training.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from fokd_pyg.training.errors import CheckpointError


def test_round_trip_and_no_temp_files(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "a" / "last.pt", {"w": torch.arange(3), "epoch": 2})
    assert load_checkpoint(path)["epoch"] == 2
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]


def test_failed_write_keeps_previous_checkpoint(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "last.pt", {"epoch": 1})

    class Unpicklable:
        def __reduce__(self):  # type: ignore[no-untyped-def]
            raise RuntimeError("cannot pickle")

    with pytest.raises(RuntimeError, match="cannot pickle"):
        save_checkpoint(path, {"epoch": 2, "bad": Unpicklable()})
    assert load_checkpoint(path)["epoch"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_corrupt_checkpoint_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "last.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="last.pt is unreadable or corrupt"):
        load_checkpoint(path)


def test_rng_state_round_trip_through_a_weights_only_file(tmp_path: Path) -> None:
    import random

    import numpy as np

    path = save_checkpoint(tmp_path / "rng.pt", {"rng": [rng_state()]})
    first = (torch.rand(3), np.random.rand(3), random.random())
    # the default torch.load (weights-only on torch >= 2.6) reads it
    set_rng_state(torch.load(path)["rng"][0])
    again = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(again[0], first[0])
    assert np.array_equal(again[1], first[1]) and again[2] == first[2]
