"""Shared pytest fixtures."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.scene_files import save_scene
from fokd_pyg.data.source import data_root
from fokd_pyg.scene import Scene


def _find_shared_data() -> Path | None:
    """The first ``shared/data`` beside the checkout or the working directory."""
    for base in (*Path(__file__).resolve().parents, Path.cwd(), *Path.cwd().parents):
        candidate = base / "shared" / "data"
        if candidate.is_dir():
            return candidate
    return None


def pytest_configure(config: pytest.Config) -> None:
    """Point the library at ``../shared/data`` (``$FOKD_DATA``) unless the caller did."""
    if not os.environ.get("FOKD_DATA"):
        found = _find_shared_data()
        if found is not None:
            os.environ["FOKD_DATA"] = str(found)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real-data folder (``$FOKD_DATA``, else ``../shared/data``); skips the test
    when it is absent."""
    root = data_root()
    if root is None:
        pytest.skip(
            "../shared/data not found: real-data tests need the Argoverse files beside the checkout"
        )
    return root


def _write_random_scenes(folder: Path, count: int, agents: int = 5, seed: int = 0) -> str:
    """Fully observed random scenes with a fixed number of agents (equal per-rank loss
    normalisers, so that DDP and one process must agree)."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        vel = rng.normal(size=(agents, 1, 2))
        pos = np.cumsum(np.repeat(vel, 50, axis=1) + 0.1 * rng.normal(size=(agents, 50, 2)), 1)
        lanes = 30
        save_scene(
            folder / f"{i:04d}.npz",
            Scene(
                scene_id=f"r{i}",
                positions=(pos + rng.uniform(-20, 20, (agents, 1, 2))).astype(np.float32),
                valid=np.ones((agents, 50), bool),
                agent_type=np.zeros(agents, np.int64),
                focal=0,
                historical_steps=20,
                lane_start=rng.uniform(-40, 40, (lanes, 2)).astype(np.float32),
                lane_vector=rng.normal(size=(lanes, 2)).astype(np.float32),
                lane_id=np.arange(lanes) // 5,
                is_intersection=np.zeros(lanes, bool),
                turn_direction=np.zeros(lanes, np.int64),
                traffic_control=np.zeros(lanes, bool),
            ),
        )
    return f"scenes:{folder}"


@pytest.fixture()
def scene_folder() -> Callable[..., str]:
    """``scene_folder(folder, count, agents=5, seed=0) -> "scenes:FOLDER"``: writes fully
    observed random scenes with lanes (a fixed agent count per scene)."""
    return _write_random_scenes
