"""Tests for fokd_pyg/scene.py: the validator, including hypothesis property tests."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fokd_pyg.scene import AgentType, Scene, SceneError


def make_scene(
    num_agents: int = 3, num_steps: int = 50, historical_steps: int = 20, num_lanes: int = 4
) -> Scene:
    rng = np.random.default_rng(0)
    positions = np.cumsum(rng.normal(size=(num_agents, num_steps, 2)), axis=1).astype(np.float32)
    return Scene(
        scene_id="unit",
        positions=positions,
        valid=np.ones((num_agents, num_steps), bool),
        agent_type=np.zeros(num_agents, np.int64),
        focal=0,
        historical_steps=historical_steps,
        lane_start=rng.normal(size=(num_lanes, 2)).astype(np.float32),
        lane_vector=np.ones((num_lanes, 2), np.float32),
        lane_id=np.arange(num_lanes),
        is_intersection=np.zeros(num_lanes, bool),
        turn_direction=np.zeros(num_lanes, np.int64),
        traffic_control=np.zeros(num_lanes, bool),
        lane_edges={"successor": np.array([[0, 1], [1, 2]])},
        source="scenes/unit.npz",
    )


def test_valid_scene_passes_and_chains() -> None:
    scene = make_scene()
    assert scene.validate() is scene
    assert (scene.num_agents, scene.num_steps, scene.future_steps, scene.num_lanes) == (
        3,
        50,
        30,
        4,
    )


def _expect(scene: Scene, field: str) -> SceneError:
    with pytest.raises(SceneError) as info:
        scene.validate()
    err = info.value
    assert err.field == field
    message = str(err)
    assert "'unit'" in message and f"'{field}'" in message and "scenes/unit.npz" in message
    return err


def test_nan_where_valid_is_rejected_but_ignored_where_invalid() -> None:
    scene = make_scene()
    scene.positions[1, 5] = np.nan
    assert "agent 1, step 5" in str(_expect(scene, "positions"))
    scene.valid[1, 5] = False
    scene.validate()


def test_infinite_position_is_rejected() -> None:
    scene = make_scene()
    scene.positions[2, 30, 1] = np.inf
    _expect(scene, "positions")


def test_empty_scene_is_rejected() -> None:
    scene = make_scene()
    scene.positions = np.zeros((0, 50, 2), np.float32)
    scene.valid = np.zeros((0, 50), bool)
    assert "empty" in str(_expect(scene, "positions"))


def test_focal_must_be_observed_at_current_step() -> None:
    scene = make_scene()
    scene.valid[0, 19] = False
    assert "current step 19" in str(_expect(scene, "focal"))
    scene = make_scene()
    scene.focal = 7
    _expect(scene, "focal")


def test_av_checked_like_focal() -> None:
    scene = make_scene()
    scene.av = 2
    scene.valid[2, 19] = False
    _expect(scene, "av")


@pytest.mark.parametrize("historical_steps", [0, 50, 51])
def test_step_counts_must_be_consistent(historical_steps: int) -> None:
    scene = make_scene()
    scene.historical_steps = historical_steps
    _expect(scene, "historical_steps")


def test_wrong_shapes_and_dtypes() -> None:
    scene = make_scene()
    scene.valid = scene.valid[:, :-1]
    _expect(scene, "valid")
    scene = make_scene()
    scene.valid = scene.valid.astype(np.int8)
    _expect(scene, "valid")
    scene = make_scene()
    scene.positions = scene.positions.astype(np.int64)
    _expect(scene, "positions")
    scene = make_scene()
    scene.agent_type = np.full(3, len(AgentType))
    _expect(scene, "agent_type")
    scene = make_scene()
    scene.lane_id = scene.lane_id[:2]
    _expect(scene, "lane_id")


def test_lane_errors() -> None:
    scene = make_scene()
    scene.lane_vector[2] = 0.0
    assert "index 2" in str(_expect(scene, "lane_vector"))
    scene = make_scene()
    scene.turn_direction[0] = 5
    _expect(scene, "turn_direction")
    scene = make_scene()
    scene.lane_edges = {"successor": np.array([[0], [9]])}
    _expect(scene, "lane_edges[successor]")
    scene = make_scene()
    scene.lane_edges = {"diagonal": np.zeros((2, 0), np.int64)}
    _expect(scene, "lane_edges")


@settings(max_examples=60, deadline=None)
@given(
    num_agents=st.integers(1, 6),
    historical_steps=st.integers(2, 10),
    future_steps=st.integers(1, 10),
    drop=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 19)), max_size=20),
)
def test_property_valid_scenes_pass(
    num_agents: int, historical_steps: int, future_steps: int, drop: list[tuple[int, int]]
) -> None:
    """Any scene whose focal is observed now, with NaNs only where unobserved, is valid."""
    scene = make_scene(num_agents, historical_steps + future_steps, historical_steps)
    for a, t in drop:
        if a < num_agents and t < scene.num_steps and not (a == 0 and t == historical_steps - 1):
            scene.valid[a, t] = False
            scene.positions[a, t] = np.nan
    scene.validate()


@settings(max_examples=60, deadline=None)
@given(
    agent=st.integers(0, 5),
    step=st.integers(0, 29),
    value=st.sampled_from([np.nan, np.inf, -np.inf]),
)
def test_property_any_non_finite_valid_position_is_caught(
    agent: int, step: int, value: float
) -> None:
    scene = make_scene(num_agents=6, num_steps=30, historical_steps=10)
    scene.positions[agent, step, step % 2] = value
    with pytest.raises(SceneError) as info:
        scene.validate()
    assert info.value.field == "positions"
    assert f"agent {agent}, step {step}" in str(info.value)


@settings(max_examples=40, deadline=None)
@given(focal=st.integers(-3, 10), num_agents=st.integers(1, 6))
def test_property_focal_index_range(focal: int, num_agents: int) -> None:
    scene = make_scene(num_agents=num_agents)
    scene.focal = focal
    if 0 <= focal < num_agents:
        scene.validate()
    else:
        with pytest.raises(SceneError, match="out of range"):
            scene.validate()


def test_scene_error_survives_pickling() -> None:
    import pickle

    err = SceneError("s1", "positions", "bad", "a.npz")
    back = pickle.loads(pickle.dumps(err))
    assert (back.scene_id, back.field, back.source, str(back)) == (
        "s1",
        "positions",
        "a.npz",
        str(err),
    )


def test_coordinates_beyond_the_extent_bound_are_rejected_naming_the_field() -> None:
    from fokd_pyg.scene import MAX_EXTENT_M

    scene = make_scene()
    origin = scene.positions[0, scene.historical_steps - 1]
    scene.positions[2, 40] = origin + [0, MAX_EXTENT_M + 1]
    assert "agent 2 at step 40" in str(_expect(scene, "positions"))
    scene.valid[2, 40] = False  # an unobserved step is not checked
    scene.validate()
    scene.lane_vector[3] = [MAX_EXTENT_M * 2, 1]
    assert "segment 3 ends" in str(_expect(scene, "lane_vector"))
    # the origin is the AV when the scene has one
    scene = make_scene()
    scene.av = 1
    scene.positions[1] += 2 * MAX_EXTENT_M
    assert "(agent 1 at step 19)" in str(_expect(scene, "positions"))


def test_a_distance_beyond_float64_is_refused_without_an_overflow_warning() -> None:
    scene = make_scene()
    scene.positions = scene.positions.astype(np.float64) + [-1.5e308, 0.0]  # all near x=-1.5e308
    scene.positions[2, 40] = [1.5e308, 0.0]  # 3e308 m from the origin, beyond float64's range
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        message = str(_expect(scene, "positions"))
    assert "agent 2 at step 40 lies more than 1.8e+308 m" in message
