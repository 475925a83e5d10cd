"""A: no code runs from a checkpoint; exports are self-describing safetensors files."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch


class _Plant:
    """Unpickling this creates ``marker`` (what a malicious checkpoint could do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (open, (str(self.marker), "w"))


def _plant(source: Path, target: Path, marker: Path) -> Path:
    """``source`` (a valid checkpoint) with a planted payload, written to ``target``."""
    ckpt = torch.load(source, weights_only=True)
    ckpt["record"]["note"] = _Plant(marker)
    target.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, target)
    return target


def test_a_planted_payload_is_refused_by_every_command(
    tmp_path: Path, teacher: Path, fast: list[str], data: str, fokd
) -> None:
    marker = tmp_path / "marker"
    planted = _plant(teacher, tmp_path / "planted" / "last.pt", marker)
    # the payload is live: a full unpickler runs it
    live = tmp_path / "live-marker"
    torch.save({"x": _Plant(live)}, tmp_path / "live.pt")
    torch.load(tmp_path / "live.pt", weights_only=False)
    assert live.exists()
    train = ["train", "--backbone", "track-mlp", *fast]
    commands = {
        "eval": ["eval", "--ckpt", planted, "--data", data, "--quiet"],
        "distill": ["distill", *fast, "--teacher", planted, "--out", tmp_path / "s"],
        "init-from": [*train, "--init-from", planted, "--out", tmp_path / "w"],
        "resume": [*train, "--resume", "--out", planted.parent],
        "plot": ["plot", "predictions", data, "--ckpt", planted, "--out", tmp_path / "p.png"],
    }
    for name, argv in commands.items():
        err = fokd(*argv).error()
        assert "refused" in err and "(io.open)" in err and str(planted) in err, name
        assert not marker.exists(), name
    assert not (tmp_path / "p.png").exists() and not (tmp_path / "w" / "last.pt").exists()


def test_a_checkpoint_of_the_old_format_is_refused_with_a_hint(
    tmp_path: Path, teacher: Path, data: str, fokd
) -> None:
    ckpt = torch.load(teacher, weights_only=True)
    ckpt["rng"][0]["numpy"] = np.random.get_state()  # what checkpoints used to hold
    old = tmp_path / "old.pt"
    torch.save(ckpt, old)
    err = fokd("eval", "--ckpt", old, "--data", data, "--quiet").error()
    assert "numpy" in err and "re-export" in err


def test_a_new_checkpoint_loads_with_the_default_torch_load(teacher: Path) -> None:
    ckpt = torch.load(teacher)  # weights_only=True is torch's default
    assert isinstance(ckpt["config"], dict) and ckpt["epoch"] == 0
    assert isinstance(ckpt["rng"][0]["python"], list)
    assert isinstance(ckpt["rng"][0]["numpy"]["keys"], torch.Tensor)


def test_export_writes_one_self_describing_file_every_command_reads(
    tmp_path: Path, teacher: Path, fast: list[str], data: str, fokd
) -> None:
    from safetensors import safe_open

    out = tmp_path / "export" / "teacher.safetensors"
    result = fokd("export", teacher, "--out", out)
    assert result.status == 0, result.err
    sha = re.search(r"sha256 ([0-9a-f]{64})", result.out)
    assert sha is not None and sha.group(1) == hashlib.sha256(out.read_bytes()).hexdigest()
    assert [p.name for p in out.parent.iterdir()] == ["teacher.safetensors"]  # no temp file
    with safe_open(str(out), framework="pt") as f:
        config = json.loads(f.metadata()["fokd_config"])
        saved = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    assert config["backbone"] == "track-mlp" and config["input"] == "map"
    for key, value in torch.load(teacher)["model"].items():
        assert torch.equal(saved[key], value), key
    # the export stands in for the .pt wherever a checkpoint is read
    assert fokd("eval", "--ckpt", out, "--ckpt", teacher, "--data", data, "--json").status == 0
    assert fokd("plot", "predictions", data, "--ckpt", out, "--out", tmp_path / "p.png").status == 0
    shutil.move(str(out), tmp_path / "teacher.safetensors")
    out = tmp_path / "teacher.safetensors"
    warm = ["train", "--backbone", "track-mlp", *fast, "--init-from", out, "--out", tmp_path / "w"]
    assert fokd(*warm).status == 0
    distilled = fokd("distill", *fast, "--teacher", out, "--out", tmp_path / "s")
    assert distilled.status == 0, distilled.err
    saved_config = torch.load(tmp_path / "s" / "last.pt")["config"]
    assert saved_config["distill"]["teacher"] == str(out)


def test_export_refuses_another_suffix(tmp_path: Path, teacher: Path, fokd) -> None:
    assert ".safetensors" in fokd("export", teacher, "--out", tmp_path / "m.pt").error()
    assert not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("name", ["last.pt", "model.safetensors"])
def test_a_truncated_checkpoint_is_a_one_line_error_naming_it(
    tmp_path: Path, teacher: Path, data: str, fokd, name: str
) -> None:
    path = tmp_path / name
    if name.endswith(".safetensors"):
        assert fokd("export", teacher, "--out", path).status == 0
    else:
        shutil.copy(teacher, path)
    path.write_bytes(path.read_bytes()[:200])
    err = fokd("eval", "--ckpt", path, "--data", data, "--quiet").error()
    assert str(path) in err and "corrupt" in err
