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


def test_lanegcn_trains_with_its_own_loss_only() -> None:
    torch.manual_seed(0)
    model, batch = build_backbone("lanegcn", "mapless"), _batch()
    out = model(batch)
    losses = PredictionObjective(model)(batch)
    assert {"loss", "cls", "reg"} <= set(losses) and "scale" not in losses
    torch.testing.assert_close(losses["loss"], losses["cls"] + losses["reg"])
    # LaneGCN predicts points: its scale output is a constant that nothing trains
    assert torch.equal(out["scale"], torch.ones_like(out["loc"]))
    assert not out["scale"].requires_grad
