"""``fokd export``: a trained network as one self-describing ``.safetensors`` file.

The file holds the network's ``state_dict`` (for a distilled run: the student) as
safetensors tensors, and in its metadata ``fokd_format`` (:data:`EXPORT_FORMAT`), the
run's config as JSON (``fokd_config``) and the epoch it was taken at (``fokd_epoch``).
Safetensors stores raw tensors and a JSON header only, so reading one runs no code.
:func:`fokd_pyg.training.checkpoint.load_trained` and every command that takes a
checkpoint read it like a ``.pt`` checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from torch import Tensor

from fokd_pyg.files import atomic_write
from fokd_pyg.training.errors import CheckpointError, UserError

__all__ = ["EXPORT_FORMAT", "export_trained", "read_export"]

#: ``fokd_format`` of the metadata of an export.
EXPORT_FORMAT = "fokd-trained-1"


def export_trained(
    checkpoint: str | os.PathLike[str], out: str | os.PathLike[str]
) -> tuple[Path, str]:
    """Write the trained network of ``checkpoint`` (``.pt`` or ``.safetensors``) to
    ``out`` (atomically); returns ``out`` and the SHA-256 of the bytes written.

    The network is built from the checkpoint's config and loaded with its weights first,
    so that an export always loads.
    """
    from safetensors.torch import save

    from fokd_pyg.training.checkpoint import load_checkpoint, load_trained

    out = Path(out)
    if out.suffix != ".safetensors":
        raise UserError(f"export: --out {out} must end in .safetensors")
    if out.resolve() == Path(checkpoint).resolve():
        raise UserError(f"export: --out {out} is the checkpoint being exported")
    model, config = load_trained(checkpoint)
    epoch = ""
    if Path(checkpoint).suffix != ".safetensors":
        epoch = str(load_checkpoint(checkpoint).get("epoch", ""))
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    metadata = {
        "fokd_format": EXPORT_FORMAT,
        "fokd_config": json.dumps(asdict(config), sort_keys=True),
        "fokd_epoch": epoch,
    }
    payload = save(tensors, metadata=metadata)
    with atomic_write(out) as f:
        f.write(payload)
    return out, hashlib.sha256(payload).hexdigest()


def read_export(path: str | os.PathLike[str]) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """The ``state_dict`` and config dict of an export written by :func:`export_trained`.

    Raises:
        FileNotFoundError: naming the file, when it does not exist.
        CheckpointError: naming the file, when it is not a readable fokd export.
    """
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            tensors = {key: f.get_tensor(key) for key in f.keys()}
    except Exception as exc:
        raise CheckpointError(f"export {path} is unreadable or corrupt: {exc}") from None
    if metadata.get("fokd_format") != EXPORT_FORMAT:
        raise CheckpointError(
            f"export {path} is not a fokd export (metadata fokd_format "
            f"{metadata.get('fokd_format')!r}, expected {EXPORT_FORMAT!r})"
        )
    try:
        config = json.loads(metadata["fokd_config"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"export {path}: unreadable fokd_config metadata ({exc})") from None
    return tensors, config
