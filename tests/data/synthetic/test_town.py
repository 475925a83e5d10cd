"""Tests for fokd_pyg/data/synthetic/town.py: determinism, indexing, timings, cache key,
the registry spec and small pickles."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from fokd_pyg.data.registry import open_source
from fokd_pyg.data.synthetic import GENERATOR_VERSION, SyntheticTown


def _same(a, b) -> bool:
    return (
        a.scene_id == b.scene_id
        and np.array_equal(a.positions, b.positions)
        and np.array_equal(a.valid, b.valid)
        and np.array_equal(a.lane_start, b.lane_start)
        and a.focal == b.focal
        and a.av == b.av
    )


def test_deterministic_and_independent_of_access_order(town: SyntheticTown) -> None:
    fresh = SyntheticTown(scenes=200, seed=3)
    backwards = [fresh[i] for i in (17, 5, 3)]
    assert _same(backwards[0], town[17]) and _same(backwards[2], town[3])
    other_seed = SyntheticTown(scenes=200, seed=4)[5]
    assert not np.array_equal(other_seed.positions[0], town[5].positions[0])
    assert town[-1].scene_id == town[199].scene_id


def test_scene_ids_and_indexing(town: SyntheticTown) -> None:
    scene = town[7]
    t = scene.scene_id.split("-")[0]
    assert scene.scene_id == f"{t}-3-000007" and t.startswith("town") and int(t[4:]) < 8
    with pytest.raises(IndexError):
        town[200]
    with pytest.raises(ValueError, match="timing"):
        SyntheticTown(timing="av3")
    with pytest.raises(ValueError, match="seed >= 0"):
        SyntheticTown(seed=-1)
    assert town[np.int64(7)].scene_id == scene.scene_id


@pytest.mark.parametrize(("timing", "obs", "fut"), [("av1", 20, 30), ("av2", 50, 60)])
def test_timings(timing: str, obs: int, fut: int) -> None:
    scene = SyntheticTown(scenes=3, seed=1, timing=timing)[2]
    assert (scene.historical_steps, scene.future_steps, scene.num_steps) == (obs, fut, obs + fut)
    assert scene.dt == pytest.approx(0.1)


def test_cache_key_covers_parameters() -> None:
    key = SyntheticTown(scenes=10, seed=2, timing="av2").cache_key()
    assert key["version"] == GENERATOR_VERSION
    assert (key["scenes"], key["seed"], key["timing"]) == (10, 2, "av2")
    base = SyntheticTown().cache_key()
    for change in ({"seed": 1}, {"towns": 3}, {"noise": 0.0}, {"map_radius": 60.0}):
        assert SyntheticTown(**change).cache_key() != base


def test_registry_spec() -> None:
    src = open_source("synthetic:scenes=5,seed=3,timing=av2")
    assert isinstance(src, SyntheticTown) and len(src) == 5
    assert (src.seed, src.timing) == (3, "av2")


def test_pickles_small_and_rebuilds_towns(town: SyntheticTown) -> None:
    blob = pickle.dumps(town)
    assert len(blob) < 10_000, "road networks are rebuilt in worker processes, not copied"
    assert _same(pickle.loads(blob)[11], town[11])
