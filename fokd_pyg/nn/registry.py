"""Backbone registry: ``fokd train --backbone NAME`` and checkpoints name models here.

Each entry builds the map-based (``input="map"``, the teacher) or the mapless
(``input="mapless"``, the student) variant of one architecture. Models follow the output
protocol of :mod:`fokd_pyg.losses` and expose named :class:`~fokd_pyg.nn.taps.Tap` s.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

from torch import nn

__all__ = ["BACKBONES", "BackboneSpec", "build_backbone"]

INPUTS = ("map", "mapless")


@dataclass(frozen=True)
class BackboneSpec:
    """Where a backbone lives and how its map/mapless variants are chosen.

    Attributes:
        module: Import path of the module holding the class.
        cls: Class name.
        kwargs: Fixed constructor arguments (e.g. ``embed_dim``).
        input_kwarg: Constructor argument that selects the map input.
        input_values: ``{"map": value, "mapless": value}`` for ``input_kwarg``.
    """

    module: str
    cls: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    input_kwarg: str = "map_source"
    input_values: dict[str, Any] = field(
        default_factory=lambda: {"map": "lane", "mapless": "proxy"}
    )


BACKBONES: dict[str, BackboneSpec] = {
    "hivt-64": BackboneSpec("fokd_pyg.nn.hivt", "HiVT", {"embed_dim": 64}),
    "hivt-128": BackboneSpec("fokd_pyg.nn.hivt", "HiVT", {"embed_dim": 128}),
    "vectornet": BackboneSpec("fokd_pyg.nn.vectornet", "VectorNet", {"embed_dim": 64}),
    "track-mlp": BackboneSpec("fokd_pyg.nn.track_mlp", "TrackMLP"),
}


def build_backbone(name: str, input: str = "map", **overrides: Any) -> nn.Module:
    """Instantiate backbone ``name`` with map (``"map"``) or mapless (``"mapless"``) input.

    ``overrides`` (e.g. ``num_modes=20``, ``dropout=0.0``) go to the constructor.
    """
    if name not in BACKBONES:
        raise ValueError(f"unknown backbone {name!r}; choose from {', '.join(BACKBONES)}")
    if input not in INPUTS:
        raise ValueError(f"input must be one of {INPUTS}, got {input!r}")
    spec = BACKBONES[name]
    cls = getattr(importlib.import_module(spec.module), spec.cls)
    kwargs = {**spec.kwargs, spec.input_kwarg: spec.input_values[input], **overrides}
    return cls(**kwargs)
