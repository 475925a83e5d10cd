"""Tests for fokd_pyg/training/loop.py: resume, logs, checkpoints, and DDP against one process."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

import fokd_pyg.training.loop as train_module
from fokd_pyg.training import TrainConfig, load_trained, train
from fokd_pyg.training.checkpoint import load_checkpoint

SceneFolder = Callable[..., str]


def config(tmp_path: Path, data: str, **kw: object) -> TrainConfig:
    base = dict(
        backbone="track-mlp",
        input="map",
        data=data,
        val_data=data,
        out=str(tmp_path / "run"),
        epochs=3,
        batch_size=4,
        cache_dir=str(tmp_path / "cache"),
        progress=False,
        model_kwargs={"dropout": 0.2, "embed_dim": 16},
    )
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


def test_training_logs_checkpoints_and_learns(tmp_path: Path, scene_folder: SceneFolder) -> None:
    data = scene_folder(tmp_path / "scenes", 16)
    cfg = config(tmp_path, data, epochs=4, lr=5e-3)
    record = train(cfg)
    lines = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [0, 1, 2, 3]
    assert lines[-1]["train/loss"] < lines[0]["train/loss"]
    assert {"val/minADE_6", "val/minFDE_6", "val/MR_6", "val/brier-minFDE_6"} <= set(record)
    # cosine annealing over the run: the learning rate falls every epoch
    lrs = [r["lr"] for r in lines]
    assert lrs[0] == pytest.approx(5e-3) and all(a > b for a, b in zip(lrs, lrs[1:]))
    model, loaded = load_trained(tmp_path / "run" / "last.pt")
    assert loaded.backbone == "track-mlp" and not model.training
    assert not list(tmp_path.joinpath("run").glob("*.tmp"))


class _Interrupt(Exception):
    pass


def test_resume_continues_bit_for_bit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scene_folder: SceneFolder
) -> None:
    data = scene_folder(tmp_path / "scenes", 12)
    straight = config(tmp_path, data, out=str(tmp_path / "straight"))
    train(straight)
    reference = load_checkpoint(tmp_path / "straight" / "last.pt")

    saves = []
    real_save = train_module.save_checkpoint

    def save_then_crash(path, payload):  # type: ignore[no-untyped-def]
        real_save(path, payload)
        if Path(path).name == "last.pt":
            saves.append(payload["epoch"])
        if len(saves) == 2:
            raise _Interrupt

    interrupted = config(tmp_path, data, out=str(tmp_path / "resumed"))
    monkeypatch.setattr(train_module, "save_checkpoint", save_then_crash)
    with pytest.raises(_Interrupt):
        train(interrupted)
    monkeypatch.setattr(train_module, "save_checkpoint", real_save)
    train(interrupted, resume=True)
    resumed = load_checkpoint(tmp_path / "resumed" / "last.pt")
    assert resumed["epoch"] == reference["epoch"] == 2
    for key, value in reference["model"].items():
        assert torch.equal(resumed["model"][key], value), key
    assert resumed["record"]["train/loss"] == reference["record"]["train/loss"]


def test_resume_without_checkpoint_names_the_file(
    tmp_path: Path, scene_folder: SceneFolder
) -> None:
    data = scene_folder(tmp_path / "scenes", 4)
    with pytest.raises(FileNotFoundError, match="last.pt"):
        train(config(tmp_path, data), resume=True)


def test_init_from_starts_a_run_from_a_checkpoint(
    tmp_path: Path, scene_folder: SceneFolder
) -> None:
    data = scene_folder(tmp_path / "scenes", 8)
    first = config(tmp_path, data, input="mapless", epochs=1, out=str(tmp_path / "first"))
    train(first)
    source = load_checkpoint(tmp_path / "first" / "last.pt")["model"]
    # lr 0: a warm-started run ends exactly where it started, a fresh one does not
    for init, out in ((str(tmp_path / "first" / "last.pt"), "warm"), (None, "cold")):
        run = config(
            tmp_path, data, input="mapless", epochs=1, lr=0.0, out=str(tmp_path / out), seed=1
        )
        run.init_from = init
        train(run)
        ckpt = load_checkpoint(tmp_path / out / "last.pt")
        assert ckpt["config"]["init_from"] == init
        same = all(torch.equal(v, source[k]) for k, v in ckpt["model"].items())
        assert same is (init is not None)


def _cli(args: list[str], env: dict[str, str], launcher: list[str] | None = None) -> None:
    cmd = [*(launcher or [sys.executable, "-m"]), "fokd_pyg.cli", "train", *args]
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]


def test_two_process_ddp_equals_one_process(tmp_path: Path, scene_folder: SceneFolder) -> None:
    data = scene_folder(tmp_path / "scenes", 16)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    common = [
        "--backbone", "track-mlp", "--data", data, "--epochs", "2", "--quiet",
        "--cache-dir", str(tmp_path / "cache"), "--preprocess-workers", "0",
        "--val-data", data, "--threads", "1", "--lr", "5e-4",
    ]  # fmt: skip
    # dropout off: the two runs draw different dropout masks otherwise
    common += ["--model-kwargs", json.dumps({"dropout": 0.0, "embed_dim": 16})]
    _cli([*common, "--out", str(tmp_path / "one"), "--batch-size", "8"], env)
    # --standalone: a local rendezvous on a free port (no fixed port to collide on)
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone",
                "--nproc_per_node", "2", "-m"]  # fmt: skip
    _cli([*common, "--out", str(tmp_path / "two"), "--batch-size", "4"], env, launcher)
    one = load_checkpoint(tmp_path / "one" / "last.pt")
    two = load_checkpoint(tmp_path / "two" / "last.pt")
    # Adam divides by the gradient's running RMS: a parameter whose gradient is ~0 (the
    # mode-logit bias: the softmax is shift-invariant) moves by float noise, up to a
    # fraction of one step (lr 5e-4). Everything else agrees far closer.
    for key, value in one["model"].items():
        torch.testing.assert_close(two["model"][key], value, atol=2.5e-4, rtol=1e-4)
    assert two["record"]["train/loss"] == pytest.approx(one["record"]["train/loss"], rel=1e-5)
    for key in ("val/minADE_6", "val/minFDE_6", "val/MR_6"):
        assert two["record"][key] == pytest.approx(one["record"][key], rel=1e-4, abs=1e-5)


def test_warmup_runs_the_first_steps_slower_and_keeps_the_cosine(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scene_folder: SceneFolder
) -> None:
    data = scene_folder(tmp_path / "scenes", 16)  # 4 batches of 4: warm-up over 6 steps
    rates: list[float] = []
    real_step = torch.optim.AdamW.step

    def recording_step(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        rates.append(self.param_groups[0]["lr"])
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", recording_step)
    cfg = config(tmp_path, data, epochs=3, lr=4e-3, warmup_epochs=1.5, val_data=None)
    train(cfg)
    cosine = [4e-3 * (1 + math.cos(math.pi * e / 3)) / 2 for e in range(3)]
    expected = [cosine[0] * (s + 1) / 6 for s in range(4)]
    expected += [cosine[1] * (s + 1) / 6 for s in range(4, 6)] + [cosine[1]] * 2
    expected += [cosine[2]] * 4
    assert rates == pytest.approx(expected)
    lines = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["lr"] for r in lines] == pytest.approx(cosine)  # the log shows the cosine value
