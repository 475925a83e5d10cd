"""Constant velocity and the best-branch map oracle on hand-built scenes."""

from __future__ import annotations

import numpy as np
import pytest

from fokd_pyg.data.baselines import constant_velocity, map_oracle
from fokd_pyg.scene import Scene, SceneError


def _polyline_lanes(lines: list[np.ndarray], successors: list[tuple[int, int]]) -> dict:
    """Scene lane fields for polylines (one lane each) and lane-level successors."""
    starts, vecs, ids, first, last = [], [], [], [], []
    offset = 0
    for k, line in enumerate(lines):
        starts.append(line[:-1])
        vecs.append(np.diff(line, axis=0))
        ids.append(np.full(len(line) - 1, k))
        first.append(offset)
        offset += len(line) - 1
        last.append(offset - 1)
    lane_id = np.concatenate(ids).astype(np.int64)
    inner = np.flatnonzero(np.diff(lane_id) == 0)
    src = np.concatenate([inner, [last[a] for a, _ in successors]]).astype(np.int64)
    dst = np.concatenate([inner + 1, [first[b] for _, b in successors]]).astype(np.int64)
    succ = np.stack([src, dst])
    num = lane_id.size
    return dict(
        lane_start=np.concatenate(starts).astype(np.float32),
        lane_vector=np.concatenate(vecs).astype(np.float32),
        lane_id=lane_id,
        is_intersection=np.zeros(num, bool),
        turn_direction=np.zeros(num, np.int64),
        traffic_control=np.zeros(num, bool),
        lane_edges={"successor": succ, "predecessor": succ[::-1].copy()},
    )


def _along(line: np.ndarray, s: np.ndarray) -> np.ndarray:
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    return np.stack([np.interp(s, arc, line[:, 0]), np.interp(s, arc, line[:, 1])], axis=1)


def _fork() -> tuple[list[np.ndarray], list[tuple[int, int]]]:
    """A 40 m lane along +x that forks into a straight lane and a left quarter circle."""
    approach = np.stack([np.linspace(0, 40, 21), np.zeros(21)], 1)
    straight = np.stack([np.linspace(40, 100, 31), np.zeros(31)], 1)
    angle = np.linspace(0, np.pi / 2, 17)
    left = np.stack([40 + 20 * np.sin(angle), 20 - 20 * np.cos(angle)], 1)
    left = np.concatenate([left, left[-1] + np.stack([np.zeros(10), np.arange(1, 11) * 2.0], 1)])
    return [approach, straight, left], [(0, 1), (0, 2)]


def _scene(track: np.ndarray, lanes: dict | None = None, historical_steps: int = 20) -> Scene:
    n_steps = track.shape[0]
    other = track + np.array([0.0, 30.0])
    return Scene(
        scene_id="hand",
        positions=np.stack([track, other]).astype(np.float64),
        valid=np.ones((2, n_steps), bool),
        agent_type=np.zeros(2, np.int64),
        focal=0,
        historical_steps=historical_steps,
        **(lanes or {}),
    ).validate()


def test_constant_velocity_straight_track() -> None:
    t = np.arange(50, dtype=np.float64)
    track = np.stack([2.0 * t, 1.0 + 0.5 * t], 1)
    track[20:] += np.array([0.0, 3.0])  # the future deviates; the prediction must not care
    pred = constant_velocity(_scene(track))
    expected = np.stack([2.0 * t[20:], 1.0 + 0.5 * t[20:]], 1)
    np.testing.assert_allclose(pred, expected, atol=1e-9)
    assert pred.shape == (30, 2)


def test_constant_velocity_over_a_gap_and_for_another_agent() -> None:
    t = np.arange(50, dtype=np.float64)
    scene = _scene(np.stack([t, 0 * t], 1))
    scene.valid[1, 18] = False  # agent 1 misses step 18: velocity over two steps
    scene.positions[1, 17] = scene.positions[1, 19] - np.array([4.0, 2.0])
    pred = constant_velocity(scene, agent=1)
    np.testing.assert_allclose(pred[0], scene.positions[1, 19] + np.array([2.0, 1.0]))
    np.testing.assert_allclose(pred[2], scene.positions[1, 19] + np.array([6.0, 3.0]))


def test_constant_velocity_needs_two_observed_steps() -> None:
    scene = _scene(np.zeros((50, 2)))
    scene.valid[0, :19] = False
    with pytest.raises(SceneError, match="only one observed step"):
        constant_velocity(scene)


@pytest.mark.parametrize("branch", [1, 2])
def test_map_oracle_is_exact_along_a_known_lane(branch: int) -> None:
    lines, succ = _fork()
    route = np.concatenate([lines[0], lines[branch][1:]])
    speed = 1.3  # metres per step
    track = _along(route, 5.0 + speed * np.arange(50))
    scene = _scene(track, _polyline_lanes(lines, succ))
    pred = map_oracle(scene)
    np.testing.assert_allclose(pred, track[20:], atol=1e-4)
    cv_fde = np.linalg.norm(constant_velocity(scene)[-1] - track[-1])
    assert (cv_fde > 5.0) == (branch == 2)  # constant velocity misses the turn


def test_map_oracle_dead_end_continues_straight() -> None:
    line = np.stack([np.linspace(0, 30, 16), np.zeros(16)], 1)
    track = np.stack([np.arange(50) * 1.0, np.zeros(50)], 1)
    scene = _scene(track, _polyline_lanes([line], []))
    np.testing.assert_allclose(map_oracle(scene), track[20:], atol=1e-4)


def test_map_oracle_off_the_lanes_falls_back_to_constant_velocity() -> None:
    lines, succ = _fork()
    t = np.arange(50, dtype=np.float64)
    track = np.stack([t, 50.0 + 0 * t], 1)  # far from every lane
    scene = _scene(track, _polyline_lanes(lines, succ))
    np.testing.assert_allclose(map_oracle(scene), constant_velocity(scene))


def test_map_oracle_needs_a_lane_graph() -> None:
    track = np.stack([np.arange(50.0), np.zeros(50)], 1)
    with pytest.raises(SceneError, match="lane_edges"):
        map_oracle(_scene(track))
    lanes = _polyline_lanes([np.stack([np.linspace(0, 60, 31), np.zeros(31)], 1)], [])
    lanes["lane_edges"] = {}
    with pytest.raises(SceneError, match="successor"):
        map_oracle(_scene(track, lanes))


def test_map_oracle_on_argoverse2() -> None:
    from fokd_pyg.data.source import data_root

    data = data_root()
    folder = None if data is None else data / "argoverse2" / "motion_forecasting"
    if folder is None or not folder.is_dir():
        pytest.skip("Argoverse 2 fixture not found in ../shared/data")
    pytest.importorskip("av2")
    pytest.importorskip("fokd_pyg.data.argoverse2")
    from fokd_pyg.data.registry import open_source

    scene = open_source(f"av2:{folder}")[0]
    pred = map_oracle(scene)
    assert pred.shape == (scene.future_steps, 2) and np.isfinite(pred).all()
    truth = scene.positions[scene.focal, scene.historical_steps :]
    cv = constant_velocity(scene)
    assert np.linalg.norm(pred[-1] - truth[-1]) < np.linalg.norm(cv[-1] - truth[-1])
