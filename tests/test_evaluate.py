"""Tests for fokd_pyg/evaluate.py: metrics of a hand-made model on hand-made batches
(known minADE / minFDE / MR / brier-minFDE, focal agents only, in their own frames), the
model's mode restored, and the metrics table."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.evaluate import evaluate, focal_predictions, format_metrics, scored_predictions


def _batch(y: list, heading: list[float], focal: list[int]) -> HeteroData:
    """Agents with scene-frame futures ``y [N, T, 2]``, one observed step, all valid."""
    data = HeteroData()
    agent = data["agent"]
    agent.y = torch.tensor(y)
    agent.heading = torch.tensor(heading)
    agent.padding_mask = torch.zeros(agent.y.shape[0], 1 + agent.y.shape[1], dtype=torch.bool)
    agent.focal_index = torch.tensor(focal)
    return data


class _Replay(nn.Module):
    """Returns the given outputs, one per call, and records its mode at every call."""

    def __init__(self, outputs: list[dict[str, Tensor]]) -> None:
        super().__init__()
        self.outputs, self.modes = list(outputs), []
        self.weight = nn.Parameter(torch.zeros(1))

    def forward(self, data: HeteroData) -> dict[str, Tensor]:
        self.modes.append(self.training)
        return self.outputs.pop(0)


def _case() -> tuple[list[HeteroData], _Replay]:
    # batch 1: scenes with focal agents 0 (heading 0) and 2 (heading pi/2: its scene-frame
    # future (0, 1), (0, 2) is (1, 0), (2, 0) in its own frame); agent 1 is not scored
    first = _batch(
        [[[1, 0], [2, 0]], [[5, 5], [6, 6]], [[0, 1], [0, 2]]], [0, 9, math.pi / 2], [0, 2]
    )
    own = torch.tensor([[1.0, 0.0], [2.0, 0.0]])
    loc = torch.full((3, 2, 2, 2), 100.0)  # agent 1: far off, and ignored
    loc[0, 0] = own + torch.tensor([0.0, 1.0])  # ADE 1, FDE 1
    loc[0, 1] = own + torch.tensor([[3.0, 0.0], [0.0, 0.0]])  # ADE 1.5, FDE 0: the min-FDE mode
    loc[2, 0] = own + torch.tensor([0.0, 4.0])  # ADE 4, FDE 4
    loc[2, 1] = own + torch.tensor([0.0, 2.5])  # ADE 2.5, FDE 2.5: a miss (> 2 m)
    pi = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, math.log(3.0)]])  # p = 1/2 and 3/4
    # batch 2: one scene, its focal agent predicted exactly by mode 0 (p = 1/2)
    second = _batch([[[0, -1], [0, -2]]], [0.0], [0])
    loc2 = torch.stack([torch.tensor([[0.0, -1.0], [0.0, -2.0]]), torch.full((2, 2), 10.0)])[None]
    outputs = [
        {"loc": loc, "scale": torch.ones_like(loc), "pi": pi},
        {"loc": loc2, "scale": torch.ones_like(loc2), "pi": torch.zeros(1, 2)},
    ]
    return [first, second], _Replay(outputs)


def test_focal_predictions_are_in_the_agents_frames() -> None:
    batches, model = _case()
    pred, target, prob = focal_predictions(batches[0], model.outputs[0])
    assert pred.shape == (2, 2, 2, 2)
    torch.testing.assert_close(target, torch.tensor([[[1.0, 0.0], [2.0, 0.0]]] * 2))
    torch.testing.assert_close(prob, torch.tensor([[0.5, 0.5], [0.25, 0.75]]))


def test_metrics_of_a_hand_made_model() -> None:
    batches, model = _case()
    model.train()
    metrics = evaluate(model, batches, k=2)
    assert metrics == pytest.approx(
        {
            "minADE_2": (1.5 + 2.5 + 0.0) / 3,  # at the min-FDE mode, not the min-ADE one
            "minFDE_2": (0.0 + 2.5 + 0.0) / 3,
            "MR_2": 1 / 3,
            "brier-minFDE_2": (0.0 + 0.25 + 2.5 + 0.0625 + 0.0 + 0.25) / 3,
        }
    )
    assert model.modes == [False, False] and model.training  # eval inside, restored after


def test_the_metrics_table_aligns_models_and_columns() -> None:
    assert format_metrics({}) == ""
    table = format_metrics(
        {
            "fokd": {"minADE_6": 1.5, "MR_6": 0.25},
            "a-long-model-name": {"minADE_6": 10.0, "MR_6": 1.0},
        }
    )
    assert table.splitlines() == [
        "model            " + "minADE_6".rjust(16) + "MR_6".rjust(16),
        "fokd             " + "1.5000".rjust(16) + "0.2500".rjust(16),
        "a-long-model-name" + "10.0000".rjust(16) + "1.0000".rjust(16),
    ]


def test_scored_agents_are_the_scored_ones_with_a_whole_future() -> None:
    batches, model = _case()
    first = batches[0]
    # agent 1 (loc 100 m off) is scored too; agent 2 (a focal agent) loses its last step
    first["agent"].is_scored = torch.tensor([True, True, True])
    first["agent"].padding_mask[2, -1] = True
    batches[1]["agent"].is_scored = torch.tensor([True])
    pred, target, prob = scored_predictions(first, model.outputs[0])
    assert pred.shape == (2, 2, 2, 2) and prob.shape == (2, 2)  # agents 0 and 1
    # agent 1's future in its own frame (heading 9 rad): a rotation keeps the lengths
    torch.testing.assert_close(target[1].norm(dim=-1), torch.tensor([50.0, 72.0]).sqrt())
    metrics = evaluate(model, batches, k=2, agents="scored")
    fde_1 = float(torch.linalg.vector_norm(torch.tensor([100.0, 100.0]) - target[1, -1]))
    assert metrics["minFDE_2"] == pytest.approx((0.0 + fde_1 + 0.0) / 3)
    assert metrics["MR_2"] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="agents must be one of"):
        evaluate(model, batches, agents="all")
