"""Shared fixtures of the VectorNet tests: small random scenes, their batch, seeded models."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.vectornet import VectorNet
from fokd_pyg.scene import Scene

T_OBS, T_FUT = 5, 6


def _random_scene(
    seed: int, num_agents: int = 4, lane_lengths: tuple[int, ...] = (3, 12, 5), name: str = ""
) -> Scene:
    """Agents on gently curving paths near the origin; straight lanes of given lengths."""
    rng = np.random.default_rng(seed)
    t = T_OBS + T_FUT
    pos = np.zeros((num_agents, t, 2))
    for n in range(num_agents):
        start = rng.uniform(-15, 15, 2)
        heading = rng.uniform(-math.pi, math.pi)
        speed, turn = rng.uniform(0.5, 2.0), rng.uniform(-0.1, 0.1)
        angles = heading + turn * np.arange(t)
        steps = speed * np.stack([np.cos(angles), np.sin(angles)], -1)
        pos[n] = start + np.cumsum(steps, 0)
    valid = np.ones((num_agents, t), bool)
    if num_agents > 2:
        valid[2, 1] = False  # a gap in agent 2's history
    agent_type = rng.integers(0, 3, num_agents)  # drawn before the lanes: same agents
    starts, vectors, ids = [], [], []
    for lane, length in enumerate(lane_lengths):
        origin = rng.uniform(-20, 20, 2)
        angle = rng.uniform(-math.pi, math.pi)
        step = 2.0 * np.array([math.cos(angle), math.sin(angle)])
        for k in range(length):
            starts.append(origin + k * step)
            vectors.append(step)
            ids.append(100 + lane)
    num = len(ids)
    return Scene(
        scene_id=name or f"random-{seed}",
        positions=pos.astype(np.float32),
        valid=valid,
        agent_type=agent_type,
        focal=0,
        historical_steps=T_OBS,
        lane_start=np.array(starts, np.float32).reshape(num, 2),
        lane_vector=np.array(vectors, np.float32).reshape(num, 2),
        lane_id=np.array(ids, np.int64),
        is_intersection=rng.random(num) < 0.3,
        turn_direction=rng.integers(0, 3, num),
        traffic_control=rng.random(num) < 0.5,
    )


def _batch_of(scenes: list[Scene]):
    graphs = [build_graph(s) for s in scenes]
    return next(iter(DataLoader(graphs, batch_size=len(graphs))))


def _model(input: str = "map", **kwargs) -> VectorNet:
    torch.manual_seed(0)
    kwargs.setdefault("historical_steps", T_OBS)
    return VectorNet(input, embed_dim=32, future_steps=T_FUT, **kwargs).eval()


@pytest.fixture
def random_scene() -> Callable[..., Scene]:
    """``random_scene(seed, num_agents=4, lane_lengths=(3, 12, 5), name="")``: a scene of
    ``T_OBS = 5`` observed and ``T_FUT = 6`` future steps, agent 2 unobserved at step 1."""
    return _random_scene


@pytest.fixture
def batch_of() -> Callable[[list[Scene]], object]:
    """``batch_of(scenes)``: the scenes' graphs as one PyG batch."""
    return _batch_of


@pytest.fixture
def make_model() -> Callable[..., VectorNet]:
    """``make_model(input="map", **kwargs)``: an eval-mode VectorNet-32 for
    ``T_OBS`` / ``T_FUT`` with the weights of ``torch.manual_seed(0)``."""
    return _model
