"""B: no run destroys another: occupied folders, the teacher's folder, a second process,
and resumes of another run are refused; more epochs on resume extend the schedule."""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from fokd_pyg.nn.registry import backbone_class
from fokd_pyg.training import TrainConfig, train


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _log(folder: Path) -> list[dict]:
    return [json.loads(x) for x in (folder / "log.jsonl").read_text().splitlines()]


def test_an_occupied_out_is_refused_unless_resumed_or_overwritten(
    tmp_path: Path, fast: list[str], fokd
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run]
    assert fokd(*argv).status == 0
    before = _sha(run / "last.pt")
    err = fokd(*argv, "--seed", "1").error()
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err
    assert _sha(run / "last.pt") == before and len(_log(run)) == 1
    # --overwrite: a fresh run; what the old one wrote is gone first
    (run / "best.pt").write_bytes(b"stale")
    with open(run / "log.jsonl", "a") as f:
        f.write('{"epoch": 99}\n')
    assert fokd(*argv, "--seed", "1", "--overwrite").status == 0
    assert not (run / "best.pt").exists()
    assert [r["epoch"] for r in _log(run)] == [0]
    assert torch.load(run / "last.pt")["config"]["seed"] == 1
    assert "--overwrite" in fokd(*argv, "--resume", "--overwrite").error()


def test_distill_into_the_teachers_folder_is_refused(
    tmp_path: Path, teacher: Path, fast: list[str], fokd
) -> None:
    before = _sha(teacher)
    for extra in ([], ["--overwrite"]):
        argv = ["distill", *fast, "--teacher", teacher, "--out", teacher.parent, *extra]
        err = fokd(*argv).error()
        assert "--teacher" in err and "lies in --out" in err
    assert _sha(teacher) == before and len(_log(teacher.parent)) == 1


def test_init_from_inside_the_out_it_overwrites_is_refused(
    tmp_path: Path, teacher: Path, fast: list[str], fokd
) -> None:
    before = _sha(teacher)
    argv = ["train", "--backbone", "track-mlp", *fast, "--init-from", teacher]
    assert "--init-from" in fokd(*argv, "--out", teacher.parent, "--overwrite").error()
    assert _sha(teacher) == before


_HOLDER = """
import sys, time
from pathlib import Path
from fokd_pyg.training.run_folder import claim
with claim(Path(sys.argv[1])):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _hold(out: Path, seconds: float) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", _HOLDER, str(out), str(seconds)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_process_on_the_same_out_fails_at_once_naming_the_holder(
    tmp_path: Path, fast: list[str], fokd
) -> None:
    out = tmp_path / "run"
    holder = _hold(out, 60)
    try:
        start = time.perf_counter()
        err = fokd("train", "--backbone", "track-mlp", *fast, "--out", out).error()
        assert time.perf_counter() - start < 10
        assert f"pid {holder.pid}" in err and "-c" in err and "--out" in err
        assert not (tmp_path / "cache").exists()  # refused before any dataset was built
    finally:
        holder.kill()
        holder.wait()


def test_the_waiting_mode_trains_once_the_holder_is_done(tmp_path: Path, data: str) -> None:
    out = tmp_path / "run"
    holder = _hold(out, 1.5)
    config = TrainConfig(
        backbone="track-mlp", data=data, out=str(out), epochs=1, batch_size=4,
        cache_dir=str(tmp_path / "cache"), progress=False, model_kwargs={"embed_dim": 8},
    )  # fmt: skip
    start = time.perf_counter()
    train(config, wait=True)
    assert holder.wait() == 0 and time.perf_counter() - start >= 1.0
    assert (out / "last.pt").exists()


@pytest.mark.parametrize(
    ("flags", "field"),
    [
        (["--lr", "0.0123"], "now 0.0123)"),
        (["--batch-size", "2"], "batch_size (saved 4, now 2)"),
        (["--seed", "3"], "seed (saved 0, now 3)"),
        (["--model-kwargs", '{"embed_dim": 16}'], "model_kwargs"),
        (["--data", "synthetic:scenes=6"], "data (saved 'scenes:"),
    ],
)
def test_a_resume_of_another_run_is_refused_naming_the_fields(
    tmp_path: Path, fast: list[str], fokd, flags: list[str], field: str
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--backbone", "track-mlp", *fast, "--out", run]
    assert fokd(*argv).status == 0
    before = _sha(run / "last.pt")
    err = fokd(*argv, *flags, "--epochs", "2", "--resume").error()
    assert "is another run" in err and field in err
    if flags[0] == "--lr":  # the saved value is the backbone's recipe's
        assert f"lr (saved {backbone_class('track-mlp').recipes['default'].lr}," in err
    if flags[0] == "--data":  # the later --data is the one in effect
        assert "now 'synthetic:scenes=6')" in err
    assert _sha(run / "last.pt") == before


def test_a_resume_after_the_teacher_changed_is_refused(
    tmp_path: Path, teacher: Path, fast: list[str], fokd
) -> None:
    student = tmp_path / "student"
    argv = ["distill", *fast, "--teacher", teacher, "--out", student]
    assert fokd(*argv).status == 0
    # the teacher is retrained in place: same path, other bytes
    retrain = ["train", "--backbone", "track-mlp", *fast, "--seed", "5", "--overwrite"]
    assert fokd(*retrain, "--out", teacher.parent).status == 0
    err = fokd(*argv, "--epochs", "2", "--resume").error()
    assert "distill.teacher_sha1" in err and "the teacher checkpoint changed" in err
    # a distillation setting is part of the run too
    assert "distill.tau" in fokd(*argv, "--tau", "0.9", "--resume").error()


def test_more_epochs_on_resume_follow_the_longer_cosine(
    tmp_path: Path, fast: list[str], fokd
) -> None:
    common = ["train", "--backbone", "track-mlp", *fast, "--lr", "0.01"]
    assert fokd(*common, "--epochs", "3", "--out", tmp_path / "straight").status == 0
    assert fokd(*common, "--epochs", "1", "--out", tmp_path / "grown").status == 0
    assert fokd(*common, "--epochs", "3", "--out", tmp_path / "grown", "--resume").status == 0
    straight, grown = _log(tmp_path / "straight"), _log(tmp_path / "grown")
    assert [r["epoch"] for r in grown] == [0, 1, 2]
    # epoch 0 ran under a 1-epoch schedule; from the resume on, the 3-epoch one
    expected = [0.01 * (1 + math.cos(math.pi * e / 3)) / 2 for e in range(3)]
    assert [r["lr"] for r in straight] == pytest.approx(expected)
    assert [r["lr"] for r in grown[1:]] == pytest.approx(expected[1:])
    assert torch.load(tmp_path / "grown" / "last.pt")["config"]["epochs"] == 3
