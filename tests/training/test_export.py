"""Tests for fokd_pyg/training/export.py: a checkpoint's network as one .safetensors file
(round trip of the state_dict and the config, its digest and metadata) and the files
read_export refuses, each naming the file."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from fokd_pyg.training.checkpoint import save_checkpoint
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.errors import CheckpointError, UserError
from fokd_pyg.training.export import EXPORT_FORMAT, export_trained, read_export
from fokd_pyg.training.setup import build_model


@pytest.fixture
def checkpoint(tmp_path: Path) -> tuple[Path, dict[str, torch.Tensor], TrainConfig]:
    """A hand-written run checkpoint of a tiny VectorNet (epoch 3) and what it holds."""
    config = TrainConfig(backbone="vectornet", model_kwargs={"embed_dim": 8}, num_modes=2)
    torch.manual_seed(0)
    state = build_model(config).state_dict()
    path = save_checkpoint(
        tmp_path / "run" / "last.pt", {"model": state, "config": asdict(config), "epoch": 3}
    )
    return path, state, config


def test_export_then_read_gives_the_state_dict_and_the_config(
    tmp_path: Path, checkpoint: tuple[Path, dict[str, torch.Tensor], TrainConfig]
) -> None:
    path, state, config = checkpoint
    out, digest = export_trained(path, tmp_path / "model.safetensors")
    assert out == tmp_path / "model.safetensors"
    assert digest == hashlib.sha256(out.read_bytes()).hexdigest()
    tensors, saved = read_export(out)
    assert tensors.keys() == state.keys()
    for key, value in state.items():
        assert torch.equal(tensors[key], value), key
    assert saved == asdict(config)
    with safe_open(str(out), framework="pt") as f:
        metadata = f.metadata()
    assert metadata["fokd_format"] == EXPORT_FORMAT and metadata["fokd_epoch"] == "3"
    assert json.loads(metadata["fokd_config"]) == asdict(config)
    assert [p.name for p in tmp_path.iterdir() if p.is_file()] == ["model.safetensors"]


def test_an_export_of_an_export_is_the_same_network(
    tmp_path: Path, checkpoint: tuple[Path, dict[str, torch.Tensor], TrainConfig]
) -> None:
    first, _ = export_trained(checkpoint[0], tmp_path / "a.safetensors")
    second, _ = export_trained(first, tmp_path / "b.safetensors")
    (a, config_a), (b, config_b) = read_export(first), read_export(second)
    assert config_a == config_b and a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    with safe_open(str(second), framework="pt") as f:
        assert f.metadata()["fokd_epoch"] == ""  # an export records no epoch of its own
    with pytest.raises(UserError, match=r"--out .*a.safetensors is the checkpoint being exported"):
        export_trained(first, first)


def test_read_export_refuses_what_is_not_a_fokd_export(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"checkpoint .*none.safetensors does not exist"):
        read_export(tmp_path / "none.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 32)
    with pytest.raises(
        CheckpointError, match=r"export .*junk.safetensors is unreadable or corrupt"
    ):
        read_export(junk)
    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(other), metadata={"format": "pt"})
    with pytest.raises(CheckpointError, match=r"other.safetensors is not a fokd export .*None"):
        read_export(other)
    broken = tmp_path / "broken.safetensors"
    save_file({"w": torch.zeros(2)}, str(broken), metadata={"fokd_format": EXPORT_FORMAT})
    with pytest.raises(CheckpointError, match=r"broken.safetensors: unreadable fokd_config"):
        read_export(broken)
