"""Tests for fokd_pyg/data/synthetic/routes.py: arc lengths, the lane pieces of a route
(route arc = lane offset + lane arc), forced and random successors, lane changes and the
straight extension off the map."""

from __future__ import annotations

import numpy as np
import pytest

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.data.synthetic.lanes import LaneMap
from fokd_pyg.data.synthetic.routes import build_route, polyline_route


def _lane_map(points: list[np.ndarray], successors: list[list[int]]) -> LaneMap:
    """A hand-made lane map: ``points`` and ``successors`` (all ``build_route`` reads);
    the other fields are consistent placeholders."""
    k = len(points)
    num_seg = np.array([len(p) - 1 for p in points])
    seg_lane = np.repeat(np.arange(k), num_seg)
    predecessors: list[list[int]] = [[] for _ in range(k)]
    for a, succ in enumerate(successors):
        for b in succ:
            predecessors[b].append(a)
    none = np.full(k, -1, np.int64)
    return LaneMap(
        points=points,
        road=np.zeros(k, np.int64),
        junction=none,
        end_junction=none,
        lane_index=np.zeros(k, np.int64),
        is_intersection=np.zeros(k, bool),
        turn_direction=np.zeros(k, np.int64),
        traffic_control=np.zeros(k, bool),
        speed_limit=np.full(k, 13.0),
        successors=successors,
        predecessors=predecessors,
        left=none,
        right=none,
        seg_start=np.concatenate([p[:-1] for p in points]),
        seg_vector=np.concatenate([np.diff(p, axis=0) for p in points]),
        seg_lane=seg_lane,
        first_seg=np.concatenate([[0], np.cumsum(num_seg)[:-1]]),
        seg_edges={},
        kerbs=[],
    )


def _arcs(points: list[np.ndarray]) -> list[np.ndarray]:
    return [
        np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        for p in points
    ]


def _chord_arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def test_polyline_route_is_one_piece_off_the_lane_graph() -> None:
    route = polyline_route(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]]))
    np.testing.assert_allclose(route.arc, [0.0, 5.0, 11.0])
    assert route.length == pytest.approx(11.0)
    assert (route.lanes, route.lane_start, route.lane_end, route.lane_offset) == (
        [-1],
        [0.0],
        [11.0],
        [0.0],
    )


def test_route_follows_successors_then_leaves_the_map_straight() -> None:
    # An L: lane 0 east along y = 0 (x = 0..10), lane 1 north along x = 10 (y = 0..10),
    # 2 m segments; lane 1 is a dead end, so the route goes on straight north.
    steps = np.arange(0.0, 11.0, 2.0)
    east = np.stack([steps, np.zeros_like(steps)], 1)
    north = np.stack([np.full_like(steps, 10.0), steps], 1)
    lm = _lane_map([east, north], [[1], []])
    route = build_route(lm, _arcs(lm.points), [0], 1, np.random.default_rng(0), 15.0)
    assert route.lanes == [0, 1, -1]
    assert route.lane_start == pytest.approx([0.0, 8.0, 18.0])
    assert route.lane_end == pytest.approx([8.0, 18.0, 418.0])
    # route arc = offset + lane arc: the route starts at lane 0's arc 2, enters lane 1 at 8.
    assert route.lane_offset[:2] == pytest.approx([-2.0, 8.0])
    np.testing.assert_allclose(route.points[0], [2.0, 0.0])
    np.testing.assert_allclose(route.points[4], [10.0, 0.0])
    np.testing.assert_allclose(route.points[9], [10.0, 10.0])
    # The extension: 10 m steps along the last direction (north), 400 m in all.
    ext = route.points[10:]
    np.testing.assert_allclose(ext[:, 0], 10.0)
    np.testing.assert_allclose(ext[:, 1], 10.0 + 10.0 * np.arange(1, 41))
    assert route.length == pytest.approx(418.0)
    np.testing.assert_allclose(route.arc, _chord_arc(route.points), atol=1e-9)


def test_forced_lanes_come_first_and_long_enough_routes_stop() -> None:
    # Lane 0 (x = 0..10) forks into lane 1 (north) and lane 2 (south), which run on into
    # lanes 3 (north) and 4 (south), both dead ends; 2 m segments, 10 m per lane.
    steps = np.arange(0.0, 11.0, 2.0)
    east = np.stack([steps, np.zeros_like(steps)], 1)
    north, south = (np.stack([np.full_like(steps, 10.0), sign * steps], 1) for sign in (1, -1))
    north2, south2 = (
        np.stack([np.full_like(steps, 10.0), sign * (10 + steps)], 1) for sign in (1, -1)
    )
    lm = _lane_map([east, north, south, north2, south2], [[1, 2], [3], [4], [], []])
    arcs = _arcs(lm.points)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        short = build_route(lm, arcs, [0, 2], 0, rng, 15.0)
        # 20 m >= 15 m and lane 2 goes on: no more lanes, no extension.
        assert short.lanes == [0, 2] and short.length == pytest.approx(20.0)
        np.testing.assert_allclose(short.points[-1], [10.0, -10.0])
        long = build_route(lm, arcs, [0, 2], 0, rng, 25.0)
        # Lane 4 is lane 2's only successor, and a dead end: straight on south.
        assert long.lanes == [0, 2, 4, -1] and long.length == pytest.approx(430.0)
        np.testing.assert_allclose(long.points[-1], [10.0, -420.0])
    taken = {
        build_route(lm, arcs, [0], 0, np.random.default_rng(seed), 15.0).lanes[1]
        for seed in range(20)
    }
    assert taken == {1, 2}, "the random successor takes both branches"


def test_lane_change_blends_into_the_neighbour() -> None:
    # Two parallel lanes, 21 points 2 m apart; the right one 3.5 m to the right.
    x = np.arange(0.0, 41.0, 2.0)
    lane, right = np.stack([x, np.zeros_like(x)], 1), np.stack([x, np.full_like(x, -3.5)], 1)
    lm = _lane_map([lane, right], [[], []])
    route = build_route(
        lm, _arcs(lm.points), [0], 0, np.random.default_rng(0), 30.0, change_to=1, change_at=2
    )
    assert route.lanes[:2] == [0, 1]
    pts = route.points[:21]
    np.testing.assert_allclose(pts[:, 0], x)
    np.testing.assert_allclose(pts[:3, 1], 0.0)  # on the start lane up to change_at
    np.testing.assert_allclose(pts[14:, 1], -3.5)  # on the neighbour from change_at + 12
    assert (np.diff(pts[:, 1]) <= 1e-12).all(), "the blend moves one way only"
    assert pts[8, 1] == pytest.approx(-1.75)  # halfway through the blend
    assert route.lane_start[1] == pytest.approx(route.lane_end[0])
    np.testing.assert_allclose(route.arc, _chord_arc(route.points), atol=1e-9)


def test_town_routes_lie_on_their_lanes(town: SyntheticTown) -> None:
    tw = town.town(0)
    lm, rng = tw.lanes, np.random.default_rng(1)
    for lane in rng.choice(np.flatnonzero(tw.road_lane), 25, replace=False).tolist():
        start = int(rng.integers(len(lm.points[lane]) - 1))
        route = build_route(lm, tw.lane_arcs, [lane], start, rng, 150.0)
        assert route.lanes[0] == lane and route.length >= 150.0 - 1e-9
        np.testing.assert_allclose(route.arc, _chord_arc(route.points), atol=1e-6)
        assert np.diff(route.arc).min() > 0
        on_graph = [x for x in route.lanes if x >= 0]
        assert all(b in lm.successors[a] for a, b in zip(on_graph, on_graph[1:]))
        assert route.lane_start[1:] == pytest.approx(route.lane_end[:-1])
        for r, piece_lane in enumerate(route.lanes):
            if piece_lane < 0:
                continue
            inside = (route.arc >= route.lane_start[r]) & (route.arc <= route.lane_end[r])
            lane_arc = route.arc[inside] - route.lane_offset[r]
            lane_pts = lm.points[piece_lane]
            want = np.stack(
                [np.interp(lane_arc, tw.lane_arcs[piece_lane], lane_pts[:, k]) for k in (0, 1)],
                1,
            )
            np.testing.assert_allclose(route.points[inside], want, atol=1e-6)
