"""Tests for fokd_pyg/nn/contract.py: every backbone declares the contract, the registry
refuses one that does not, and fokd_pyg/distill/ knows no backbone."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch import Tensor, nn
from torch_geometric.data import Batch

import fokd_pyg.distill
from fokd_pyg.data.registry import open_source
from fokd_pyg.distill import Distiller
from fokd_pyg.distill.schedule import StepDecay, parse_schedule
from fokd_pyg.graph import build_graph
from fokd_pyg.nn import registry
from fokd_pyg.nn.contract import (
    OUTPUT_DISTRIBUTIONS,
    Backbone,
    BackboneContractError,
    Recipe,
    check_backbone,
)
from fokd_pyg.nn.registry import BACKBONES, BackboneSpec, build_backbone
from fokd_pyg.nn.taps import Tap


@pytest.mark.parametrize("name", list(BACKBONES))
@pytest.mark.parametrize("input", ["map", "mapless"])
def test_every_registered_backbone_declares_the_contract(name: str, input: str) -> None:
    model = build_backbone(name, input, num_modes=3)
    assert isinstance(model, Backbone)
    assert model.output_distribution in OUTPUT_DISTRIBUTIONS
    assert model.requires_map is (input == "map")
    assert model.num_modes == 3 and model.historical_steps == 20 and model.future_steps == 30
    for spec in model.paper_schedules:
        parse_schedule(spec)
    assert {"default", "paper"} <= set(model.recipes)


def test_the_paper_schedules_are_the_papers() -> None:
    hivt = build_backbone("hivt-64")
    fd, od = (parse_schedule(s) for s in hivt.paper_schedules)
    assert (fd(9), fd(10)) == (10.0, 0.1)
    assert [od(e) for e in (0, 9, 10, 19, 20, 39, 40, 63)] == pytest.approx(
        [1.0, 1.0, 0.1, 0.1, 0.01, 0.01, 0.001, 0.001]
    )
    vn = build_backbone("vectornet")
    fd, od = (parse_schedule(s) for s in vn.paper_schedules)
    assert fd == StepDecay(1.0, [10], values=[0.1]) and od == StepDecay(50.0, [10], values=[0.1])
    assert hivt.distill_taps == ("agent", "map", "fusion", "global")
    assert vn.distill_taps == ("agent", "map", "fusion")


class _Incomplete(nn.Module):
    output_distribution = "laplace"
    distill_taps = ("agent", "nowhere")
    decoder_hidden_tap = "decoder_hidden"
    recipes = {"default": Recipe()}  # no "paper"

    def __init__(self, input: str = "map", num_modes: int = 6) -> None:
        super().__init__()
        self.input, self.num_modes = input, num_modes
        self.historical_steps, self.future_steps = 20, 30
        self.tap_agent, self.tap_hidden = Tap("agent"), Tap("decoder_hidden")

    @property
    def requires_map(self) -> bool:
        return self.input == "map"

    def forward(self, data: object) -> dict[str, Tensor]:
        raise NotImplementedError


def test_the_registry_refuses_a_backbone_naming_what_it_lacks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import sys
    import types

    module = types.ModuleType("_incomplete_backbone")
    module._Incomplete = _Incomplete  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "_incomplete_backbone", module)
    monkeypatch.setitem(
        BACKBONES, "incomplete", BackboneSpec("_incomplete_backbone", "_Incomplete")
    )
    with pytest.raises(BackboneContractError) as err:
        build_backbone("incomplete")
    text = str(err.value)
    assert "backbone 'incomplete' (_Incomplete)" in text
    assert "paper_schedules" in text and "recipes" in text
    assert "distill_taps" not in text  # present; its taps are checked once the rest holds
    _Incomplete.paper_schedules = ("1", "1")  # type: ignore[attr-defined]
    _Incomplete.recipes = {"default": Recipe(), "paper": Recipe()}
    try:
        with pytest.raises(BackboneContractError, match=r"taps \['nowhere'\]"):
            build_backbone("incomplete")
    finally:
        del _Incomplete.paper_schedules  # type: ignore[attr-defined]
        _Incomplete.recipes = {"default": Recipe()}


def test_check_backbone_rejects_a_bad_distribution_and_step_count() -> None:
    model = build_backbone("track-mlp")
    model.future_steps = 0
    with pytest.raises(BackboneContractError, match="future_steps"):
        check_backbone(model)
    model.future_steps = 30
    type(model).output_distribution = "cauchy"  # type: ignore[misc]
    try:
        with pytest.raises(BackboneContractError, match="output_distribution"):
            check_backbone(model)
    finally:
        type(model).output_distribution = "laplace"  # type: ignore[misc]


def test_the_distill_package_names_no_backbone() -> None:
    folder = Path(fokd_pyg.distill.__file__).parent
    names = re.compile(r"hivt|vectornet|track.?mlp|lanegcn|densetnt", re.IGNORECASE)
    hits = [
        f"{path.name}:{number}: {line.strip()}"
        for path in sorted(folder.glob("*.py"))
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if names.search(line)
    ]
    assert hits == []
    assert registry.__name__ == "fokd_pyg.nn.registry"


def test_a_vectornet_pair_distils_through_from_example_with_no_extra_arguments(
    tmp_path: Path, scene_folder: Callable[..., str]
) -> None:
    source = open_source(scene_folder(tmp_path, 2, agents=3))
    batch = Batch.from_data_list([build_graph(source[i]) for i in range(2)])
    torch.manual_seed(0)
    teacher = build_backbone("vectornet", "map", embed_dim=16).eval()
    student = build_backbone("vectornet", "mapless", embed_dim=16)
    distiller = Distiller.from_example(teacher, student, batch)
    assert distiller.feature_taps == ("agent", "map", "fusion")
    assert distiller.lambda_od(0) == 50.0  # the VectorNet paper's weight, from the teacher
    losses = distiller(batch)
    losses["loss"].backward()
    assert torch.isfinite(losses["loss"]) and float(losses["fkd"].detach()) != 0.0
    assert all(p.grad is None for p in teacher.parameters())


def test_every_backbone_takes_input_map_or_mapless() -> None:
    import inspect

    from fokd_pyg.nn.contract import INPUTS, MAP_NODES, check_input
    from fokd_pyg.nn.registry import BACKBONES, backbone_class

    assert INPUTS == ("map", "mapless") and set(MAP_NODES) == set(INPUTS)
    assert check_input("mapless", "X") == "mapless"
    with pytest.raises(ValueError, match="X: input must be 'map' or 'mapless', got 'proxy'"):
        check_input("proxy", "X")
    for name in BACKBONES:
        signature = inspect.signature(backbone_class(name))
        assert "input" in signature.parameters, name
        assert "map_source" not in signature.parameters, name
