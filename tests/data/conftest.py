"""Shared fixtures of the data tests: small random scenes and a graph comparison."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from fokd_pyg.graph import SceneGraph
from fokd_pyg.scene import Scene


def _random_scene(seed: int, t_obs: int = 4, t_fut: int = 3) -> Scene:
    """A valid scene with 2-5 agents within ~15 m and 0-6 lane segments; odd seeds get
    lane-graph edges, so graphs differ in which edge types they have."""
    rng = np.random.default_rng(seed)
    n, t, lanes = int(rng.integers(2, 6)), t_obs + t_fut, int(rng.integers(0, 7))
    valid = rng.random((n, t)) > 0.2
    valid[0] = True
    edges = {"successor": np.array([[0], [1]])} if lanes > 1 and seed % 2 else {}
    return Scene(
        scene_id=f"rand-{seed}",
        positions=(rng.normal(size=(n, t, 2)) * 5).astype(np.float32),
        valid=valid,
        agent_type=rng.integers(0, 3, n),
        focal=0,
        historical_steps=t_obs,
        av=None if seed % 3 else 0,
        lane_start=(rng.normal(size=(lanes, 2)) * 5).astype(np.float32),
        lane_vector=np.ones((lanes, 2), np.float32),
        lane_id=np.arange(lanes),
        is_intersection=rng.random(lanes) > 0.5,
        turn_direction=rng.integers(0, 3, lanes),
        traffic_control=np.zeros(lanes, bool),
        lane_edges=edges,
    )


def _assert_same_graph(got: SceneGraph, want: SceneGraph) -> None:
    got_d, want_d = got.to_dict(), want.to_dict()
    assert type(got) is SceneGraph
    assert got_d.keys() == want_d.keys()
    for store, attrs in want_d.items():
        assert got_d[store].keys() == attrs.keys(), store
        for attr, value in attrs.items():
            if isinstance(value, torch.Tensor):
                assert got_d[store][attr].dtype == value.dtype, (store, attr)
                assert torch.equal(got_d[store][attr], value), (store, attr)
            else:
                assert got_d[store][attr] == value, (store, attr)


@pytest.fixture
def random_scene() -> Callable[..., Scene]:
    """``random_scene(seed, t_obs=4, t_fut=3)``: a deterministic random scene (see
    :func:`_random_scene`)."""
    return _random_scene


@pytest.fixture
def assert_same_graph() -> Callable[[SceneGraph, SceneGraph], None]:
    """``assert_same_graph(got, want)``: the same stores, attributes, dtypes and values."""
    return _assert_same_graph
