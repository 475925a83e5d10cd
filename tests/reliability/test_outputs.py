"""F: best.pt by validation minFDE_6 beside last.pt, log.csv beside log.jsonl, eval --json."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch


def test_best_checkpoint_log_csv_and_json_eval(
    tmp_path: Path, fast: list[str], data: str, fokd
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run, "--epochs", "4"]
    assert fokd(*argv, "--val-data", data, "--lr", "0.05").status == 0
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    scores = [r["val/minFDE_6"] for r in log]
    best = torch.load(run / "best.pt")
    assert best["epoch"] == scores.index(min(scores))
    assert best["record"]["val/minFDE_6"] == min(scores)
    assert torch.load(run / "last.pt")["best"] == {"epoch": best["epoch"], "value": min(scores)}
    # log.csv: one row per epoch, the same numbers as log.jsonl
    with open(run / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [0, 1, 2, 3]
    assert [float(r["val/minFDE_6"]) for r in rows] == pytest.approx(scores)
    # eval --json: machine-readable, and best.pt scores what its record says
    result = fokd("eval", "--ckpt", run / "best.pt", "--ckpt", run / "last.pt", "--data", data,
                  "--quiet", "--json", "--cache-dir", tmp_path / "cache")  # fmt: skip
    assert result.status == 0, result.err
    table = json.loads(result.out)
    assert set(table) == {"run/best.pt", "run/last.pt"}
    assert table["run/best.pt"]["minFDE_6"] == pytest.approx(min(scores), rel=1e-5)
    assert table["run/last.pt"]["minFDE_6"] == pytest.approx(scores[-1], rel=1e-5)


def test_without_validation_data_there_is_no_best_checkpoint(
    tmp_path: Path, fast: list[str], fokd
) -> None:
    run = tmp_path / "run"
    assert fokd("train", "--backbone", "track-mlp", *fast, "--out", run).status == 0
    assert (run / "last.pt").exists() and (run / "log.csv").exists()
    assert not (run / "best.pt").exists()


def test_tensorboard_scalars_are_the_logged_numbers_of_each_epoch(
    tmp_path: Path, fast: list[str], data: str, fokd
) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run, "--epochs", "2"]
    assert fokd(*argv, "--val-data", data, "--tensorboard").status == 0
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    for name in ("train/loss", "val/minFDE_6", "lr"):
        steps = [(e.step, e.value) for e in events.Scalars(name)]
        assert steps == [(r["epoch"], pytest.approx(r[name], rel=1e-6)) for r in log], name
    assert not (tmp_path / "plain" / "tensorboard").exists()
    assert fokd("train", "--backbone", "track-mlp", *fast, "--out", tmp_path / "plain").status == 0
    assert not (tmp_path / "plain" / "tensorboard").exists()  # only when asked
