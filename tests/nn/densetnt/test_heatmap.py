"""Tests for fokd_pyg/nn/densetnt/heatmap.py: the focal agent's goal heat map in the world
frame lies on the scene's lanes and sums to one."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fokd_pyg.data.registry import open_source
from fokd_pyg.nn.densetnt import DenseTNT, MaplessDenseTNT
from fokd_pyg.nn.densetnt.heatmap import focal_goal_heatmap
from fokd_pyg.training import TrainConfig


def _segment_distance(points: np.ndarray, start: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """``[P]`` distance of every point to the nearest of the segments ``start + t vector``."""
    rel = points[:, None] - start[None]  # [P, L, 2]
    t = np.clip((rel * vector).sum(-1) / np.maximum((vector**2).sum(-1), 1e-9), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * vector, axis=-1).min(1)


@pytest.mark.parametrize("index", [0, 3])
def test_the_goals_lie_on_the_lanes_in_the_world_frame(index: int) -> None:
    scene = open_source("synthetic:scenes=4,seed=2")[index]
    torch.manual_seed(0)
    goals, prob = focal_goal_heatmap(
        DenseTNT(hidden_dim=32, optimiser_steps=10), scene, TrainConfig()
    )
    assert goals.shape[1] == 2 and goals.shape[0] == prob.shape[0] > 100
    assert prob.sum() == pytest.approx(1.0) and (prob > 0).all()
    # sparse goals are lane points, dense ones on the 1 m grid at most two cells from a
    # rounded one: at most 2.5 m off on each axis, within 2.5 * sqrt(2) = 3.54 m
    dist = _segment_distance(
        goals, scene.lane_start.astype(np.float64), scene.lane_vector.astype(np.float64)
    )
    assert dist.max() < 3.54 and np.median(dist) < 1.5
    # and around the focal agent (within the 50 m lane box of its focal frame)
    focal = scene.positions[scene.focal, scene.historical_steps - 1]
    assert np.abs(goals - focal).max() < 50.0 * np.sqrt(2) + 3.0


def test_a_model_without_goals_is_refused_by_name() -> None:
    scene = open_source("synthetic:scenes=1")[0]
    with pytest.raises(ValueError, match="MaplessDenseTNT draws no goal heat map"):
        focal_goal_heatmap(MaplessDenseTNT(hidden_dim=32), scene, TrainConfig())
