"""Checkpoints: everything a bit-for-bit resume needs, in one weights-only ``torch.save`` file.

A checkpoint holds tensors and plain Python data only (dicts, lists, strings, numbers,
None): the config as a dict, the RNG states as tensors, ints and lists. It is read with
``torch.load(..., weights_only=True)``, which unpickles no other object, so that opening
a checkpoint never runs code; a file that needs more (a checkpoint written before this
format, which pickled numpy's RNG state, or a planted payload) is refused with a
:class:`~fokd_pyg.training.errors.CheckpointError`.

:func:`load_trained` and :func:`trained_config` also read the ``.safetensors`` files of
``fokd export`` (:mod:`fokd_pyg.training.export`).
"""

from __future__ import annotations

import os
import pickle
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from fokd_pyg.files import atomic_write
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.errors import CheckpointError
from fokd_pyg.training.setup import build_model

__all__ = [
    "load_checkpoint",
    "load_trained",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
    "trained_config",
    "trained_weights",
]


def save_checkpoint(path: str | os.PathLike[str], payload: dict[str, Any]) -> Path:
    """Write ``payload`` (tensors and plain data) to ``path`` atomically
    (:func:`fokd_pyg.files.atomic_write`)."""
    path = Path(path)
    with atomic_write(path) as f:
        torch.save(payload, f)
    return path


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`, weights-only.

    Raises:
        FileNotFoundError: naming the file, when it does not exist.
        CheckpointError: naming the file, when it is corrupt or holds anything but
            tensors and plain data (nothing of it is run).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL (\S+)", str(exc))
        if found is None:
            raise CheckpointError(f"checkpoint {path} is unreadable or corrupt") from None
        raise CheckpointError(
            f"checkpoint {path} holds a pickled object ({found.group(1)}) and is refused, "
            "since unpickling it could run code (a checkpoint written before weights-only "
            "checkpoints, or not by fokd): re-export it from a trusted copy or retrain"
        ) from None
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt: {first}") from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"checkpoint {path} is not a fokd checkpoint (not a dict)")
    return ckpt


def rng_state() -> dict[str, Any]:
    """The state of every random generator the training loop touches, as tensors and
    plain data: numpy's as its key array and ints, Python's as a list."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": [int(version), [int(x) for x in internal], gauss_next],
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore a state from :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    npy = state["numpy"]
    keys = npy["keys"].numpy().astype(np.uint32)
    np.random.set_state((npy["kind"], keys, npy["pos"], npy["has_gauss"], npy["cached_gaussian"]))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def config_of(saved: dict[str, Any], path: str | os.PathLike[str]) -> TrainConfig:
    """The :class:`TrainConfig` of a saved config dict (fields it does not know dropped)."""
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {path} has no config")
    known = set(TrainConfig.__dataclass_fields__)
    return TrainConfig(**{k: v for k, v in saved.items() if k in known})


def trained_weights(path: str | os.PathLike[str]) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """The trained network's ``state_dict`` and the config dict of a ``.pt`` checkpoint or
    a ``.safetensors`` export (for a distilled run: the student)."""
    if Path(path).suffix == ".safetensors":
        from fokd_pyg.training.export import read_export

        return read_export(path)
    ckpt = load_checkpoint(path)
    if not isinstance(ckpt.get("model"), dict) or not isinstance(ckpt.get("config"), dict):
        raise CheckpointError(f"checkpoint {path} is not a fokd checkpoint (no model or config)")
    return ckpt["model"], ckpt["config"]


def trained_config(path: str | os.PathLike[str]) -> TrainConfig:
    """The config a checkpoint (``.pt`` or ``.safetensors``) was trained with."""
    return config_of(trained_weights(path)[1], path)


def load_trained(
    path: str | os.PathLike[str], device: str = "cpu"
) -> tuple[nn.Module, TrainConfig]:
    """The trained network of a checkpoint or export (for a distilled run: the student)
    and its config."""
    state, saved = trained_weights(path)
    config = config_of(saved, path)
    model = build_model(config)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise CheckpointError(
            f"checkpoint {path}: its weights do not fit backbone {config.backbone!r}: {first}"
        ) from None
    return model.to(device).eval(), config
