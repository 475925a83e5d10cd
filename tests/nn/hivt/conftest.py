"""Shared fixtures of the HiVT tests: one thread, small random scenes, seeded models."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pytest
import torch

from fokd_pyg.nn.hivt import HiVT
from fokd_pyg.scene import Scene

T_OBS, T_FUT = 20, 30


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """Tiny graphs run fastest on one thread (and do not fight other jobs for the cores)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def random_scene(seed: int, n: int = 6, lanes: int = 40, sid: str | None = None) -> Scene:
    """A small random scene: smooth tracks, some late starts, a gap, one agent leaving."""
    rng = np.random.default_rng(seed)
    t = np.arange(T_OBS + T_FUT)
    heading = rng.uniform(-np.pi, np.pi, n)[:, None] + rng.normal(0, 0.02, (n, 1)) * t
    speed = rng.uniform(0.2, 1.2, (n, 1, 1))
    vel = np.stack([np.cos(heading), np.sin(heading)], -1) * speed
    pos = rng.uniform(-25, 25, (n, 1, 2)) + np.cumsum(vel, 1)
    valid = np.ones((n, t.size), bool)
    if n >= 4:
        valid[2, :6] = False  # starts late
        valid[3, 8:11] = False  # a gap: BOS inside the history
        valid[n - 1, T_OBS - 1 :] = False  # gone at the current step
    ang = rng.uniform(-np.pi, np.pi, lanes)
    return Scene(
        scene_id=sid or f"scene{seed}",
        positions=pos,
        valid=valid,
        agent_type=rng.integers(0, 6, n).astype(np.int64),
        focal=0,
        historical_steps=T_OBS,
        av=1 if n > 1 else None,
        lane_start=rng.uniform(-40, 40, (lanes, 2)),
        lane_vector=np.stack([np.cos(ang), np.sin(ang)], -1) * rng.uniform(0.5, 2.0, (lanes, 1)),
        lane_id=np.arange(lanes) // 4,
        is_intersection=rng.random(lanes) < 0.3,
        turn_direction=rng.integers(0, 3, lanes).astype(np.int64),
        traffic_control=rng.random(lanes) < 0.3,
    )


def seeded_model(input: str = "map", seed: int = 0, **kwargs: object) -> HiVT:
    """An eval-mode HiVT-64 with the weights of ``torch.manual_seed(seed)``."""
    torch.manual_seed(seed)
    return HiVT(64, input=input, **kwargs).eval()  # type: ignore[arg-type]


@pytest.fixture
def make_scene() -> Callable[..., Scene]:
    """:func:`random_scene`."""
    return random_scene


@pytest.fixture
def make_model() -> Callable[..., HiVT]:
    """:func:`seeded_model`."""
    return seeded_model
