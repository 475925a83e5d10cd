"""Tests for fokd_pyg/nn/registry.py: names, classes without building, the map / mapless
choice, constructor arguments, and the checks every built model goes through."""

from __future__ import annotations

import sys
import types

import pytest
from torch import nn

from fokd_pyg.nn import registry
from fokd_pyg.nn.contract import BackboneContractError
from fokd_pyg.nn.densetnt import DenseTNTBackbone
from fokd_pyg.nn.hivt import HiVT
from fokd_pyg.nn.registry import (
    BACKBONES,
    INPUTS,
    BackboneSpec,
    backbone_class,
    build_backbone,
    check_backbone_name,
    reads_lane_edges,
)
from fokd_pyg.nn.vectornet import VectorNet


def test_unknown_backbone_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown backbone 'hivt-32'; choose from hivt-64"):
        build_backbone("hivt-32")


def test_check_backbone_name_gives_the_entry_or_every_name() -> None:
    assert check_backbone_name("hivt-128") == BackboneSpec(
        "fokd_pyg.nn.hivt", "HiVT", {"embed_dim": 128}
    )
    with pytest.raises(ValueError) as err:
        check_backbone_name("VectorNet")  # names are case-sensitive
    assert all(name in str(err.value) for name in BACKBONES)


def test_backbone_class_imports_without_building() -> None:
    assert backbone_class("hivt-64") is HiVT
    assert backbone_class("vectornet") is VectorNet
    assert backbone_class("densetnt") is DenseTNTBackbone
    assert isinstance(backbone_class("track-mlp"), type)


def test_the_input_picks_the_variant_and_overrides_reach_the_constructor() -> None:
    assert INPUTS == ("map", "mapless")
    teacher = build_backbone("hivt-64", "map", num_modes=2)
    student = build_backbone("hivt-64", "mapless", embed_dim=32)
    assert (teacher.input, teacher.embed_dim, teacher.num_modes) == ("map", 64, 2)
    assert (student.input, student.embed_dim, student.num_modes) == ("mapless", 32, 6)
    with pytest.raises(ValueError, match=r"input must be one of \('map', 'mapless'\), got 'lanes'"):
        build_backbone("hivt-64", "lanes")


class _AlwaysMap(nn.Module):
    """A model that claims to read the map whatever it is asked for."""

    def __init__(self, input: str = "map", num_modes: int = 6) -> None:
        super().__init__()
        self.input = input

    @property
    def requires_map(self) -> bool:
        return True


@pytest.fixture
def fake_backbone(monkeypatch: pytest.MonkeyPatch) -> str:
    """``"always-map"``, registered for this test (module ``_always_map``)."""
    module = types.ModuleType("_always_map")
    module._AlwaysMap = _AlwaysMap  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "_always_map", module)
    monkeypatch.setitem(BACKBONES, "always-map", BackboneSpec("_always_map", "_AlwaysMap"))
    return "always-map"


def test_a_model_whose_requires_map_contradicts_the_input_is_refused(fake_backbone: str) -> None:
    with pytest.raises(
        BackboneContractError,
        match=r"'always-map' built with input='mapless' reports requires_map=True",
    ):
        build_backbone(fake_backbone, "mapless")


def test_every_built_model_goes_through_the_contract_check(
    fake_backbone: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[nn.Module, str]] = []

    def check(model: nn.Module, name: str) -> nn.Module:
        seen.append((model, name))
        return model

    with monkeypatch.context() as patched:
        patched.setattr(registry, "check_backbone", check)
        model = build_backbone(fake_backbone, "map")
    assert seen == [(model, "always-map")] and isinstance(model, _AlwaysMap)
    with pytest.raises(BackboneContractError, match="always-map"):  # the real check
        build_backbone(fake_backbone, "map")


def test_only_the_backbones_that_read_lane_edges_declare_it(fake_backbone: str) -> None:
    readers = {name for name in BACKBONES if reads_lane_edges(name)}
    assert readers == {"lanegcn", "track-mlp"}
    _AlwaysMap.reads_lane_edges = "yes"  # type: ignore[attr-defined]
    try:
        with pytest.raises(BackboneContractError, match="reads_lane_edges"):
            registry.check_backbone(_AlwaysMap(), fake_backbone)
    finally:
        del _AlwaysMap.reads_lane_edges  # type: ignore[attr-defined]
