"""Tests for fokd_pyg/data/synthetic/scenario.py: valid, realistic scenes (focal agent,
AV, agent mix, agents entering and leaving the view), focal futures that turn, the map
value (oracle vs constant velocity, proxies) and planned agents that turn only after
the current step."""

from __future__ import annotations

import numpy as np

from fokd_pyg.data.baselines import constant_velocity, map_oracle
from fokd_pyg.data.stats import proxy_coverage, trajectory_errors, turns
from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.scene import AgentType, Scene


def test_scenes_are_valid_and_realistic(scenes: list[Scene]) -> None:
    agents = np.array([s.num_agents for s in scenes])
    lanes = np.array([s.num_lanes for s in scenes])
    for s in scenes:
        s.validate()
        assert s.valid[s.focal].all(), "the focal agent is observed at every step"
        assert s.av is not None and s.av != s.focal
        assert s.agent_type[s.av] == AgentType.VEHICLE
        assert s.agent_type[s.focal] == AgentType.VEHICLE
    assert 10 <= np.median(agents) <= 30 and agents.max() <= 40
    assert 300 <= np.median(lanes) <= 1500
    types = np.bincount(np.concatenate([s.agent_type for s in scenes]), minlength=6)
    assert types[AgentType.PEDESTRIAN] > 0 and types[AgentType.CYCLIST] > 0
    partial = sum(int((~s.valid.all(axis=1)).sum()) for s in scenes)
    entering = sum(int((~s.valid[:, 0] & s.valid[:, -1]).sum()) for s in scenes)
    leaving = sum(int((s.valid[:, 0] & ~s.valid[:, -1]).sum()) for s in scenes)
    assert partial > 0.1 * agents.sum() and entering > 0 and leaving > 0


def test_focal_futures_turn(scenes: list[Scene]) -> None:
    share = np.mean([turns(s) for s in scenes])
    assert share >= 0.4


def test_map_oracle_beats_constant_velocity(scenes: list[Scene]) -> None:
    cv = [trajectory_errors(constant_velocity(s), s)[1] for s in scenes]
    oracle = [trajectory_errors(map_oracle(s), s)[1] for s in scenes]
    assert np.mean(oracle) / np.mean(cv) < 0.6  # measured about 0.40 on seed 3


def test_proxies_cover_focal_futures(scenes: list[Scene]) -> None:
    assert np.nanmean([proxy_coverage(s) for s in scenes]) > 0.1  # measured about 0.25


def _history_turns(scene) -> bool:
    """Whether the focal agent's observed track already turns (> 20 degrees between its
    first and last 0.5 s chords, both at least 1 m long)."""
    p = scene.positions[scene.focal, : scene.historical_steps].astype(np.float64)
    first, last = p[5] - p[0], p[-1] - p[-6]
    if min(np.linalg.norm(first), np.linalg.norm(last)) < 1.0:
        return False
    turn = np.arctan2(last[1], last[0]) - np.arctan2(first[1], first[0])
    return abs(np.angle(np.exp(1j * turn))) > np.radians(20.0)


def test_planned_agents_turn_only_after_the_current_step() -> None:
    # every focal agent is the planned one, driving towards a junction
    town = SyntheticTown(scenes=80, seed=3, junction_share=1.0, turn_bias=0.0)
    scenes = [town[i] for i in range(len(town))]
    assert np.mean([_history_turns(s) for s in scenes]) <= 0.05  # measured 0.0
    assert np.mean([turns(s) for s in scenes]) >= 0.05  # the turn is in the future
