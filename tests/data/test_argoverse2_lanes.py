"""Tests for fokd_pyg/data/argoverse2_lanes.py: an Argoverse 2 map's lane segments as a
scene's lane arrays (no av2 and no data needed)."""

from __future__ import annotations

from typing import Any

import numpy as np

from fokd_pyg.data.argoverse2_files import LaneRecord
from fokd_pyg.data.argoverse2_lanes import lane_arrays, turn_direction
from fokd_pyg.scene import SceneError, TurnDirection


def _arc(degrees: float, points: int = 10) -> np.ndarray:
    """A polyline heading +x that bends by ``degrees`` (counter-clockwise positive)."""
    theta = np.radians(np.linspace(0.0, degrees, points - 1))
    steps = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])


def test_turn_direction_hand_cases() -> None:
    assert turn_direction(np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])) == TurnDirection.NONE
    assert turn_direction(_arc(90)) == TurnDirection.LEFT
    assert turn_direction(_arc(-90)) == TurnDirection.RIGHT
    assert turn_direction(_arc(20)) == TurnDirection.NONE
    assert turn_direction(_arc(20), threshold_deg=10) == TurnDirection.LEFT
    # a U-turn to the left (170 degrees) is still left, and rotation does not matter
    c, s = np.cos(2.0), np.sin(2.0)
    assert turn_direction(_arc(170) @ np.array([[c, s], [-s, c]])) == TurnDirection.LEFT


def test_lane_arrays_of_lanes_of_different_lengths() -> None:
    """The per-pair path of the side edges (lanes of unequal segment counts)."""

    def lane(map_id: int, y: float, points: int, **kwargs: Any) -> LaneRecord:
        line = np.stack([np.linspace(0.0, 10.0, points), np.full(points, y)], axis=1)
        return LaneRecord(map_id, line, False, kwargs.get("succ", ()), kwargs.get("left"), None)

    records = [lane(1, 0.0, 4, left=2, succ=(9,)), lane(2, 3.5, 3)]
    arrays, map_ids = lane_arrays(records, 30.0, lambda f, m: SceneError("s", f, m))
    assert map_ids.tolist() == [1, 2] and arrays["lane_id"].tolist() == [0, 0, 0, 1, 1]
    # segment midpoints x: lane 0 at 1.67, 5, 8.33; lane 1 at 2.5, 7.5
    np.testing.assert_array_equal(arrays["lane_edges"]["left"], [[0, 1, 2], [3, 3, 4]])
    assert arrays["lane_edges"]["right"].shape == (2, 0)
    np.testing.assert_array_equal(arrays["lane_edges"]["successor"], [[0, 1, 3], [1, 2, 4]])
