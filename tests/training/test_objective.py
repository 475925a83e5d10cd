"""Tests for fokd_pyg/training/objective.py: which loss a backbone trains with, and the
objective protocol."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from torch import Tensor, nn
from torch_geometric.data import Batch

from fokd_pyg.data.registry import open_source
from fokd_pyg.graph import build_graph
from fokd_pyg.losses import prediction_loss, training_targets
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.training.objective import (
    Objective,
    PredictionObjective,
    backbone_loss,
    predictor_of,
)


def _batch() -> Batch:
    source = open_source("synthetic:scenes=2,seed=3")
    return Batch.from_data_list([build_graph(source[i]) for i in range(2)])


def test_the_library_loss_for_a_backbone_without_its_own() -> None:
    torch.manual_seed(0)
    model, batch = build_backbone("track-mlp", embed_dim=8), _batch()
    objective = PredictionObjective(model)
    assert isinstance(objective, Objective) and predictor_of(objective) is model
    out = model.eval()(batch)
    y, valid = training_targets(model, batch)
    expected = prediction_loss(out, y, valid, "laplace")
    got = objective(batch)
    assert {"loss", "reg", "cls"} <= set(got)
    torch.testing.assert_close(got["loss"], expected["loss"])


class _OwnLoss(nn.Module):
    output_distribution = "gaussian"

    def __init__(self) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(()))
        self.calls: list[str] = []

    def forward(self, data: Any) -> dict[str, Tensor]:
        return {"loc": self.weight.expand(1, 1, 1, 2)}

    def prediction_loss(self, out: dict[str, Tensor], data: Any) -> dict[str, Tensor]:
        self.calls.append("prediction_loss")
        value = out["loc"].sum() * 3.0
        return {"loss": value, "reg": value, "cls": value * 0}


def test_a_backbone_loss_of_its_own_is_used() -> None:
    model = _OwnLoss()
    assert float(PredictionObjective(model)(None)["loss"].detach()) == 6.0
    assert backbone_loss(model, model(None), None)["loss"].item() == 6.0
    model.training_loss = lambda data: {"loss": torch.tensor(1.5)}  # type: ignore[assignment]
    assert float(PredictionObjective(model)(None)["loss"]) == 1.5  # training_loss wins
    assert model.calls == ["prediction_loss", "prediction_loss"]


def test_predictor_of_unwraps_and_refuses_what_is_not_an_objective() -> None:
    model = _OwnLoss()
    wrapper = nn.Module()
    wrapper.module = PredictionObjective(model)  # as DistributedDataParallel holds it
    assert predictor_of(wrapper) is model
    with pytest.raises(TypeError, match="not a training objective"):
        predictor_of(nn.Linear(2, 2))


def test_lanegcn_trains_with_its_own_loss_and_a_detached_scale_term() -> None:
    torch.manual_seed(0)
    model, batch = build_backbone("lanegcn", "mapless"), _batch()
    out = model(batch)
    losses = PredictionObjective(model)(batch)
    assert {"loss", "cls", "reg", "scale"} <= set(losses)
    torch.testing.assert_close(losses["loss"], losses["cls"] + losses["reg"] + losses["scale"])
    # the scale term reads the locations detached: it trains the variance branch (and the
    # hidden features it reads), never the layers that output the locations
    own = model.prediction_loss(out, batch)
    reg_out = list(model.header.reg_out.parameters())
    from_scale = torch.autograd.grad(own["scale"], [model.variance_head.weight, *reg_out],
                                     retain_graph=True, allow_unused=True)  # fmt: skip
    assert float(from_scale[0].abs().sum()) > 0
    assert all(g is None or float(g.abs().sum()) == 0 for g in from_scale[1:])
    from_total = torch.autograd.grad(own["loss"], reg_out, retain_graph=True)
    from_lanegcn = torch.autograd.grad(own["cls"] + own["reg"], reg_out)
    for total, lanegcn in zip(from_total, from_lanegcn, strict=True):
        torch.testing.assert_close(total, lanegcn)
