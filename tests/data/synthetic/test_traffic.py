"""Tests for fokd_pyg/data/synthetic/traffic.py: speed caps and car following in whole
scenes, the all-way stop (one at a time, the longest waiting first) and following
distance in hand-placed simulations."""

from __future__ import annotations

import numpy as np

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.data.synthetic.routes import build_route
from fokd_pyg.data.synthetic.traffic import DriverParams, simulate
from fokd_pyg.scene import AgentType


def test_traffic_speeds_noise_and_following() -> None:
    clean = SyntheticTown(scenes=30, seed=5, noise=0.0)
    noisy = SyntheticTown(scenes=30, seed=5, noise=0.07)
    close = pairs = 0
    for i in range(30):
        a, b = clean[i], noisy[i]
        diff = (b.positions - a.positions)[a.valid]
        assert 0.05 < diff.std() < 0.09
        veh = a.agent_type == AgentType.VEHICLE
        step = np.linalg.norm(np.diff(a.positions, axis=1), axis=-1) / a.dt
        ok = a.valid[:, 1:] & a.valid[:, :-1] & veh[:, None]
        assert step[ok].max() <= 15.5
        p, v = a.positions[veh], a.valid[veh]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        iu = np.triu_indices(p.shape[0], 1)
        close += ((d < 2.0) & v[:, None] & v[None])[iu].any(axis=1).sum()
        pairs += iu[0].size
    assert close < 0.02 * pairs, "vehicles keep their distance"


def _junction_approaches(town: SyntheticTown) -> tuple:
    """A controlled junction of the pool with two approach lanes from different roads."""
    for t in range(town.towns):
        tw = town.town(t)
        lm = tw.lanes
        for j, junction in enumerate(tw.net.junctions):
            if not junction.controlled:
                continue
            lanes = [a for a in tw.approach if lm.end_junction[a] == j]
            roads = {}
            for a in lanes:
                roads.setdefault(int(lm.road[a]), a)
            if len(roads) >= 2:
                return tw, list(roads.values())[:2]
    raise AssertionError("no controlled junction with two approaches")


def _simulate(tw, lanes_and_starts: list[tuple[int, float, float]], steps: int = 150):
    lm = tw.lanes
    rng = np.random.default_rng(0)
    routes, s0 = [], []
    for lane, before, _ in lanes_and_starts:
        arc = tw.lane_arcs[lane]
        point = int(np.searchsorted(arc, arc[-1] - before))
        routes.append(build_route(lm, tw.lane_arcs, [lane], point, rng, 200.0))
        s0.append(0.0)
    n = len(routes)
    params = DriverParams(
        s0=np.array(s0),
        v0=np.array([v for *_, v in lanes_and_starts]),
        v_desired=np.full(n, 12.0),
        headway=np.full(n, 1.2),
        accel=np.full(n, 2.0),
        length=np.full(n, 4.6),
        solid=np.ones(n, bool),
    )
    pos = simulate(routes, params, lm.speed_limit, lm.junction, tw.controlled, steps)
    arcs = [
        np.array([r.arc[np.argmin(np.linalg.norm(r.points - p, axis=1))] for p in pos[i]])
        for i, r in enumerate(routes)
    ]
    return routes, pos, arcs


def test_all_way_stop_and_yielding(town: SyntheticTown) -> None:
    tw, (a, b) = _junction_approaches(town)
    routes, pos, arcs = _simulate(tw, [(a, 35.0, 8.0), (b, 35.0, 8.0)])
    inside = []
    for i, route in enumerate(routes):
        line = route.lane_start[1]  # the connector starts at the stop line
        speed = np.linalg.norm(np.diff(pos[i], axis=0), axis=1) / 0.1
        before = arcs[i][1:] < line - 2.3
        stopped = np.flatnonzero(before & (speed < 0.5))
        assert stopped.size >= 10, "waits at least 1 s at the stop line"
        entered = np.flatnonzero(arcs[i] > line - 2.3 + 2.0)
        assert entered.size and entered[0] > stopped[0] + 10
        clear = np.flatnonzero(arcs[i] > line + 10.0)
        inside.append((entered[0], clear[0] if clear.size else len(arcs[i])))
        assert route.lane_end[1] > line + 10.0
    (_, first_clear), (second_in, _) = sorted(inside)
    assert second_in >= first_clear - 3, "one at a time: the second waits for the first"


def test_follower_keeps_its_distance(town: SyntheticTown) -> None:
    tw, (a, _) = _junction_approaches(town)
    _, pos, _ = _simulate(tw, [(a, 20.0, 0.0), (a, 60.0, 12.0)], steps=60)
    gap = np.linalg.norm(pos[0] - pos[1], axis=1)
    assert gap.min() > 4.6 + 1.0, "no rear-end collision"
    speed = np.linalg.norm(np.diff(pos[1], axis=0), axis=1) / 0.1
    assert speed[-10:].max() < speed[:5].min()  # it slowed down behind the leader
