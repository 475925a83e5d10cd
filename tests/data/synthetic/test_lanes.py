"""Tests for fokd_pyg/data/synthetic/lanes.py: the segment-level lane graph (as cut into
scenes) and the lane attributes, turn lanes included."""

from __future__ import annotations

import numpy as np

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.data.synthetic.roads import LANE_WIDTH
from fokd_pyg.scene import Scene, TurnDirection


def test_lane_graph_consistency(town: SyntheticTown, scenes: list[Scene]) -> None:
    per_direction = {
        n
        for t in range(town.towns)
        for r in town.town(t).net.roads
        for n in (r.lanes_forward, r.lanes_backward)
    }
    assert per_direction == {1, 2, 3}
    for s in scenes[:40]:
        start, vec = s.lane_start.astype(np.float64), s.lane_vector.astype(np.float64)
        succ = s.lane_edges["successor"]
        assert np.abs(start[succ[1]] - (start[succ[0]] + vec[succ[0]])).max() < 1e-3
        assert {tuple(e) for e in succ.T} == {tuple(e) for e in s.lane_edges["predecessor"][::-1].T}
        # Successors inside a lane chain consecutive segments.
        same = s.lane_id[succ[0]] == s.lane_id[succ[1]]
        assert (succ[1][same] == succ[0][same] + 1).all()
        # lane_id groups contiguous segments.
        assert np.count_nonzero(np.diff(s.lane_id)) == np.unique(s.lane_id).size - 1
        left, right = s.lane_edges["left"], s.lane_edges["right"]
        assert {tuple(e) for e in left.T} == {tuple(e) for e in right[::-1].T}
        mid = start + vec / 2
        gap = np.linalg.norm(mid[right[0]] - mid[right[1]], axis=1)
        assert np.abs(gap - LANE_WIDTH).max() < 0.6
        cos = np.einsum("ij,ij->i", vec[right[0]], vec[right[1]]) / (
            np.linalg.norm(vec[right[0]], axis=1) * np.linalg.norm(vec[right[1]], axis=1)
        )
        assert cos.min() > 0.9
        # The right neighbour lies to the right of the driving direction.
        d = mid[right[1]] - mid[right[0]]
        assert (vec[right[0], 0] * d[:, 1] - vec[right[0], 1] * d[:, 0] < 0).all()
        seg = np.linalg.norm(vec, axis=1)
        assert 1.0 < seg.min() and seg.max() < 3.0 and abs(np.median(seg) - 2.0) < 0.2


def test_lane_attributes(town: SyntheticTown) -> None:
    lm = town.town(1).lanes
    conn = lm.road < 0
    assert lm.is_intersection[conn].all() and not lm.is_intersection[~conn].any()
    assert (lm.turn_direction[~conn] == TurnDirection.NONE).all()
    assert {1, 2} <= set(lm.turn_direction[conn].tolist())
    assert lm.traffic_control.any() and not lm.traffic_control.all()
    # Turn lanes: left turns leave from the innermost lane of an approach and right turns
    # from the outermost, except where the approach has no straight move at all (the
    # stem of a T-junction), whose other lanes take the nearest turn.
    approaches = np.flatnonzero(~conn & (lm.end_junction >= 0))
    assert all(lm.successors[a] for a in approaches), "no approach lane is a dead end"
    for lane in approaches:
        kinds = {int(lm.turn_direction[c]) for c in lm.successors[lane]}
        side = approaches[(lm.road[approaches] == lm.road[lane])]
        side = side[lm.end_junction[side] == lm.end_junction[lane]]
        has_straight = any(lm.turn_direction[c] == 0 for a in side for c in lm.successors[a])
        if TurnDirection.LEFT in kinds and has_straight:
            assert lm.lane_index[lane] == 0
        if TurnDirection.RIGHT in kinds and has_straight:
            assert lm.right[lane] < 0
