"""Tests for fokd_pyg/nn/densetnt/vectors.py: the focal frame and the agent / lane vector
rows."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fokd_pyg.graph import SceneGraph, build_graph
from fokd_pyg.nn.densetnt.vectors import (
    agent_vectors,
    focal_frame,
    focal_index,
    kept_segments,
    lane_vectors,
    to_frame,
)
from fokd_pyg.scene import Scene


def test_the_focal_frame_puts_the_focal_agent_at_the_origin_heading_up(
    graphs: list[SceneGraph],
) -> None:
    data = graphs[0]
    origin, angle = focal_frame(data)
    focal = int(focal_index(data))
    track = data["agent"].pos[focal]
    local = to_frame(track, torch.zeros(track.shape[0], dtype=torch.long), (origin, angle))
    assert local[-1].abs().max() < 1e-5
    direction = local[-1] + local[-2] - local[-5] - local[-6]
    assert abs(direction[0].item()) < 1e-4 and direction[1].item() > 0


def _close(got: torch.Tensor, want: list) -> None:
    torch.testing.assert_close(got, torch.tensor(want, dtype=got.dtype), rtol=0, atol=1e-5)


def _hand_graph() -> SceneGraph:
    """Two agents observed for 6 steps and 3 lane segments, placed so that their focal-frame
    coordinates are known: the focal agent drives along +x at 1 m per step to (15, 5);
    agent 1 (the AV) drives along -y at x = 12; lane 7 runs ahead of the focal agent from
    (18, 5) in two 2 m segments, lane 9 starts 3 m to its left at (15, 8)."""
    t = np.arange(9, dtype=np.float32)
    pos = np.zeros((2, 9, 2), np.float32)
    pos[0] = np.stack([10 + t, np.full(9, 5.0)], -1)
    pos[1] = np.stack([np.full(9, 12.0), 20 - t], -1)
    scene = Scene(
        scene_id="hand",
        positions=pos,
        valid=np.ones((2, 9), bool),
        agent_type=np.array([0, 1]),
        focal=0,
        historical_steps=6,
        av=1,
        lane_start=np.array([[18, 5], [20, 5], [15, 8]], np.float32),
        lane_vector=np.array([[2, 0], [2, 0], [0, 2]], np.float32),
        lane_id=np.array([7, 7, 9]),
        is_intersection=np.array([False, True, False]),
        turn_direction=np.array([0, 1, 2]),
        traffic_control=np.array([True, False, False]),
    )
    return build_graph(scene)


def test_agent_vectors_are_focal_frame_rows_with_their_flags() -> None:
    graph = _hand_graph()
    agents = agent_vectors(graph, focal_frame(graph), 32)
    rows = agents.features
    assert rows.shape == (12, 32) and agents.polyline.tolist() == [0] * 6 + [1] * 6
    focal, other = rows[:6], rows[6:]
    # the focal track ends at the origin, coming from -y (heading up)
    ends = [[0.0, -5.0], [0.0, -4.0], [0.0, -3.0], [0.0, -2.0], [0.0, -1.0], [0.0, 0.0]]
    _close(focal[:, 2:4], ends)
    assert focal[0, 0:2].tolist() == pytest.approx([0.0, -5.0], abs=1e-5)  # first: no move
    # agent 1 at (12, 15) now: 3 m behind and 10 m to the right of the focal agent
    assert other[-1, 2:4].tolist() == pytest.approx([-10.0, -3.0], abs=1e-5)
    assert rows[:, 4].tolist()[:6] == pytest.approx([(s - 5) / 6 for s in range(6)])
    assert focal[:, 5].eq(1).all() and other[:, 6].eq(1).all()  # one-hot type
    assert rows[:, 11].eq(1).all()  # agent
    assert focal[:, 12].eq(1).all() and other[:, 12].eq(0).all()  # focal
    assert focal[:, 13].eq(0).all() and other[:, 13].eq(1).all()  # AV
    assert rows[:, 14:].eq(0).all()  # the lane columns
    with pytest.raises(ValueError, match="dim must be >= 25, got 24"):
        agent_vectors(graph, focal_frame(graph), 24)


def test_lane_vectors_and_their_centreline_points() -> None:
    graph = _hand_graph()
    lanes = lane_vectors(graph, focal_frame(graph), 32)
    assert lanes.polyline.tolist() == [0, 0, 1] and lanes.batch.tolist() == [0, 0]
    rows = lanes.features
    assert rows[:, :21].eq(0).all() and rows[:, -1].eq(1).all()
    expect = [
        [0, 3, 0, 5, 0, 1, 0, 0, 1, 0],  # start, end, junction, turn one-hot, control, index
        [0, 5, 0, 7, 1, 0, 1, 0, 0, 1],
        [-3, 0, -5, 0, 0, 0, 0, 1, 0, 0],
    ]
    _close(rows[:, 21:31], expect)
    assert lanes.points.shape == (2, 3, 2)  # the longest polyline: 2 segments
    assert lanes.point_mask.sum(-1).tolist() == [3, 2]  # s segments, s + 1 points
    _close(lanes.points[lanes.point_mask], [[0, 3], [0, 5], [0, 7], [-3, 0], [-5, 0]])
    # a 4 m box (Chebyshev, focal frame) keeps the segments starting at (0, 3) and (-3, 0)
    frame = focal_frame(graph)
    assert kept_segments(graph, frame, 4.0).tolist() == [True, False, True]
    near = lane_vectors(graph, frame, 32, map_range=4.0)
    assert near.polyline.tolist() == [0, 1] and near.point_mask.sum(-1).tolist() == [2, 2]


def test_the_frame_falls_back_to_the_heading_and_needs_a_focal_agent() -> None:
    graph = _hand_graph()
    graph["agent"].heading[0] = 1.0  # not the track's direction
    fallback = 1.0 - 0.5 * math.pi
    assert focal_frame(graph)[1].item() != pytest.approx(fallback)  # the track's direction
    graph["agent"].padding_mask[0, 3] = True  # a gap within the last six points
    assert focal_frame(graph)[1].item() == pytest.approx(fallback)
    del graph["agent"].focal_index
    with pytest.raises(ValueError, match="DenseTNT needs agent.focal_index.*hand"):
        focal_index(graph)
