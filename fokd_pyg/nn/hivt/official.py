"""Loading the official HiVT weights (github.com/ZikangZhou/HiVT) into :class:`HiVT`.

Key mapping (official -> here). :class:`HiVT` keeps the official module tree, so the
mapping is the identity on every parameter name, e.g.
``local_encoder.aa_encoder.lin_q.weight``,
``local_encoder.temporal_encoder.transformer_encoder.layers.0.self_attn.in_proj_weight``,
``local_encoder.al_encoder.is_intersection_embed``,
``global_interactor.global_interactor_layers.2.lin_k_edge.weight``, ``decoder.pi.6.bias``;
except that:

* a leading ``model.`` or ``module.`` (wrapper / DDP prefixes) is removed;
* ``local_encoder.temporal_encoder.attn_mask`` (the official causal-mask buffer) is
  dropped: the causal mask is implicit here;
* a whole Lightning checkpoint (a dict with a ``state_dict`` entry) is unwrapped.

The official model is map-based; a mapless student (``input="mapless"``) has
``agent_type_embed`` / ``age_embed`` instead of the three lane-attribute embeddings, so
loading official weights into it needs ``strict=False`` (those stay as initialised).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import Tensor, nn

__all__ = ["load_official_state_dict", "local_to_official_key", "official_to_local_key"]

_PREFIXES = ("model.", "module.")
_DROPPED = frozenset({"local_encoder.temporal_encoder.attn_mask"})


def official_to_local_key(key: str) -> str | None:
    """This package's name for an official state-dict key, or None for a dropped buffer."""
    for prefix in _PREFIXES:
        if key.startswith(prefix):
            key = key[len(prefix) :]
    return None if key in _DROPPED else key


def local_to_official_key(key: str) -> str:
    """The official name of one of :class:`HiVT`'s state-dict keys (inverse mapping)."""
    return key


def load_official_state_dict(
    model: nn.Module, state_dict: Mapping[str, Any], strict: bool = True
) -> Any:
    """Copy an official HiVT ``state_dict`` (or a Lightning checkpoint) into ``model``.

    Args:
        model: A :class:`~fokd_pyg.nn.hivt.HiVT` of the checkpoint's size.
        state_dict: Official keys -> tensors, or a checkpoint dict with ``state_dict``.
        strict: Raise on missing or unexpected keys (after mapping) as
            :meth:`torch.nn.Module.load_state_dict` does.

    Returns:
        The ``(missing_keys, unexpected_keys)`` named tuple of ``load_state_dict``.
    """
    if "state_dict" in state_dict and isinstance(state_dict["state_dict"], Mapping):
        state_dict = state_dict["state_dict"]
    mapped: dict[str, Tensor] = {}
    for key, value in state_dict.items():
        local = official_to_local_key(key)
        if local is None:
            continue
        if local in mapped:
            raise KeyError(f"official keys map twice onto {local!r} (last from {key!r})")
        mapped[local] = value
    return model.load_state_dict(mapped, strict=strict)
