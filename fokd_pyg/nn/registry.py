"""Backbone registry: ``fokd train --backbone NAME`` and checkpoints name models here.

Each entry builds the map-based (``input="map"``, the teacher) or the mapless
(``input="mapless"``, the student) variant of one architecture. Every model built here is
checked against the backbone contract (:mod:`fokd_pyg.nn.contract`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

from torch import nn

from fokd_pyg.nn.contract import INPUTS, BackboneContractError, check_backbone

__all__ = [
    "BACKBONES",
    "INPUTS",
    "BackboneSpec",
    "backbone_class",
    "build_backbone",
    "check_backbone_name",
    "graph_options",
    "reads_lane_edges",
]


@dataclass(frozen=True)
class BackboneSpec:
    """Where a backbone lives and its fixed constructor arguments.

    Attributes:
        module: Import path of the module holding the class.
        cls: Class name.
        kwargs: Fixed constructor arguments (e.g. ``embed_dim``); ``input`` is given
            by :func:`build_backbone`.
    """

    module: str
    cls: str
    kwargs: dict[str, Any] = field(default_factory=dict)


BACKBONES: dict[str, BackboneSpec] = {
    "hivt-64": BackboneSpec("fokd_pyg.nn.hivt", "HiVT", {"embed_dim": 64}),
    "hivt-128": BackboneSpec("fokd_pyg.nn.hivt", "HiVT", {"embed_dim": 128}),
    "vectornet": BackboneSpec("fokd_pyg.nn.vectornet", "VectorNet", {"embed_dim": 64}),
    "track-mlp": BackboneSpec("fokd_pyg.nn.track_mlp", "TrackMLP"),
    "lanegcn": BackboneSpec("fokd_pyg.nn.lanegcn", "LaneGCN"),
    "densetnt": BackboneSpec("fokd_pyg.nn.densetnt", "DenseTNTBackbone"),
}


def check_backbone_name(name: str) -> BackboneSpec:
    """The registry entry of ``name``; an unknown name is a ``ValueError`` listing them."""
    if name not in BACKBONES:
        raise ValueError(f"unknown backbone {name!r}; choose from {', '.join(BACKBONES)}")
    return BACKBONES[name]


def backbone_class(name: str) -> type[nn.Module]:
    """The class of backbone ``name`` (its contract's class attributes, without building)."""
    spec = check_backbone_name(name)
    return getattr(importlib.import_module(spec.module), spec.cls)


def reads_lane_edges(name: str) -> bool:
    """Whether backbone ``name`` reads the lane -> lane edge types (its class's optional
    ``reads_lane_edges`` declaration, :mod:`fokd_pyg.nn.contract`)."""
    return bool(getattr(backbone_class(name), "reads_lane_edges", False))


def graph_options(name: str, model_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Graph-building arguments backbone ``name`` asks for (its class's optional
    ``graph_options(**model_kwargs)`` classmethod, :mod:`fokd_pyg.nn.contract`), e.g.
    LaneGCN's stored dilated lane relations; ``{}`` for most backbones."""
    options = getattr(backbone_class(name), "graph_options", None)
    return dict(options(**(model_kwargs or {}))) if options is not None else {}


def build_backbone(name: str, input: str = "map", **overrides: Any) -> nn.Module:
    """Instantiate backbone ``name`` with map (``"map"``) or mapless (``"mapless"``) input.

    ``overrides`` (e.g. ``num_modes=20``, ``dropout=0.0``) go to the constructor. The model
    is checked against the backbone contract (:func:`~fokd_pyg.nn.contract.check_backbone`).
    """
    spec = check_backbone_name(name)
    if input not in INPUTS:
        raise ValueError(f"input must be one of {INPUTS}, got {input!r}")
    kwargs = {**spec.kwargs, "input": input, **overrides}
    model = backbone_class(name)(**kwargs)
    wanted = input == "map"
    if getattr(model, "requires_map", None) is not wanted:
        raise BackboneContractError(
            f"backbone {name!r} built with input={input!r} reports requires_map="
            f"{getattr(model, 'requires_map', None)!r}"
        )
    return check_backbone(model, name)
