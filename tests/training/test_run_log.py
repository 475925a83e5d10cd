"""Tests for fokd_pyg/training/run_log.py: log.jsonl and log.csv written from the
checkpoint's log, whole, every time."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from fokd_pyg.training.run_log import write_logs

LOG = [
    {"epoch": 0, "train/loss": 1.5},
    {"epoch": 1, "train/loss": 1.25, "val/minADE_6": 2.0},
    {"epoch": 2, "val/minADE_6": 1.75, "train/loss": 1.0},
]


def test_jsonl_has_one_record_per_epoch(tmp_path: Path) -> None:
    write_logs(tmp_path, LOG)
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == LOG


def test_csv_columns_in_order_of_first_appearance_with_empty_cells(tmp_path: Path) -> None:
    write_logs(tmp_path, LOG)
    text = (tmp_path / "log.csv").read_text()
    assert text == "epoch,train/loss,val/minADE_6\n0,1.5,\n1,1.25,2.0\n2,1.0,1.75\n"
    rows = list(csv.DictReader(text.splitlines()))
    assert rows[0] == {"epoch": "0", "train/loss": "1.5", "val/minADE_6": ""}


def test_every_write_replaces_both_files_and_leaves_no_temporary(tmp_path: Path) -> None:
    write_logs(tmp_path, LOG)
    write_logs(tmp_path, LOG[:1])  # a resumed run's log after its first epoch
    assert (tmp_path / "log.jsonl").read_text() == json.dumps(LOG[0]) + "\n"
    assert (tmp_path / "log.csv").read_text() == "epoch,train/loss\n0,1.5\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "log.jsonl"]
