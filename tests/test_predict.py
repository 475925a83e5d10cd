"""Tests for fokd_pyg/predict.py: predictions return to the world frame exactly."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.predict import focal_prediction, run_name
from fokd_pyg.training import TrainConfig


class _Oracle(nn.Module):
    """Predicts the true future (agent frame) in mode 0 and zeros elsewhere."""

    def forward(self, data):  # type: ignore[no-untyped-def]
        y, _ = agent_frame_targets(data)
        loc = torch.zeros(y.shape[0], 3, *y.shape[1:])
        loc[:, 0] = y
        pi = torch.tensor([2.0, 0.0, 0.0]).expand(y.shape[0], 3)
        return {"loc": loc, "scale": torch.ones_like(loc), "pi": pi}


def test_oracle_prediction_lands_on_the_world_frame_future() -> None:
    scene = SyntheticTown(scenes=3, seed=5)[2]
    world, prob = focal_prediction(_Oracle(), scene, TrainConfig())
    truth = scene.positions[scene.focal, scene.historical_steps :]
    np.testing.assert_allclose(world[0], truth, atol=2e-3)
    current = scene.positions[scene.focal, scene.historical_steps - 1]
    np.testing.assert_allclose(world[1], np.broadcast_to(current, truth.shape), atol=2e-3)
    assert prob.shape == (3,) and abs(prob.sum() - 1) < 1e-6 and prob[0] > prob[1]


def test_run_names() -> None:
    assert run_name(TrainConfig(input="map")) == "teacher"
    assert run_name(TrainConfig(input="mapless")) == "mapless"
    assert run_name(TrainConfig(input="mapless", distill={"teacher": "x"})) == "FOKD"
