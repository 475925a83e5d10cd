"""Atomic checkpoints: everything a bit-for-bit resume needs, in one ``torch.save`` file."""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fokd_pyg.files import atomic_write
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.setup import build_model

__all__ = [
    "load_checkpoint",
    "load_trained",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
    "trained_config",
]


def save_checkpoint(path: str | os.PathLike[str], payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically (:func:`fokd_pyg.files.atomic_write`)."""
    path = Path(path)
    with atomic_write(path) as f:
        torch.save(payload, f)
    return path


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        # Our own files: configs and RNG states need the full unpickler.
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise RuntimeError(f"checkpoint {path} is unreadable or corrupt: {exc}") from exc


def rng_state() -> dict[str, Any]:
    """The state of every random generator the training loop touches."""
    state = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore a state from :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _config_of(ckpt: dict[str, Any]) -> TrainConfig:
    known = set(TrainConfig.__dataclass_fields__)
    return TrainConfig(**{k: v for k, v in ckpt["config"].items() if k in known})


def trained_config(path: str | os.PathLike[str]) -> TrainConfig:
    """The config a checkpoint was trained with."""
    return _config_of(load_checkpoint(path))


def load_trained(
    path: str | os.PathLike[str], device: str = "cpu"
) -> tuple[nn.Module, TrainConfig]:
    """The trained network of a checkpoint (for a distilled run: the student) and its config."""
    ckpt = load_checkpoint(path)
    config = _config_of(ckpt)
    model = build_model(config)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), config
