"""The synthetic town: determinism, validity, timing, lane graph, traffic, map value."""

from __future__ import annotations

import numpy as np
import pytest

from fokd_pyg.data.baselines import constant_velocity, map_oracle
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.stats import proxy_coverage, trajectory_errors, turns
from fokd_pyg.data.synthetic import GENERATOR_VERSION, SyntheticTown
from fokd_pyg.data.synthetic.roads import LANE_WIDTH
from fokd_pyg.scene import AgentType, TurnDirection


@pytest.fixture(scope="module")
def town() -> SyntheticTown:
    return SyntheticTown(scenes=200, seed=3)


@pytest.fixture(scope="module")
def scenes(town: SyntheticTown) -> list:
    return [town[i] for i in range(len(town))]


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


def test_scenes_are_valid_and_realistic(scenes: list) -> None:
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


@pytest.mark.parametrize(("timing", "obs", "fut"), [("av1", 20, 30), ("av2", 50, 60)])
def test_timings(timing: str, obs: int, fut: int) -> None:
    scene = SyntheticTown(scenes=3, seed=1, timing=timing)[2]
    assert (scene.num_obs, scene.num_future, scene.num_steps) == (obs, fut, obs + fut)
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


def test_junctions_have_3_and_4_arms_at_irregular_angles(town: SyntheticTown) -> None:
    counts, off_grid, curved = [], [], 0
    for t in range(town.towns):
        net = town.town(t).net
        counts += net.arm_counts()
        for j in net.junctions:
            for r in j.roads:
                line = net.roads[r].centreline
                end = (
                    line[0]
                    if np.linalg.norm(line[0] - j.position) < np.linalg.norm(line[-1] - j.position)
                    else line[-1]
                )
                ang = np.degrees(np.arctan2(*(end - j.position)[::-1])) % 90.0
                off_grid.append(min(ang, 90.0 - ang))
        for road in net.roads:
            h = np.unwrap(np.arctan2(*np.diff(road.centreline, axis=0).T[::-1]))
            curved += np.degrees(np.abs(h[-1] - h[0])) > 20.0
    assert set(counts) == {3, 4}
    assert np.mean(off_grid) > 5.0, "arms are not all on a square grid"
    assert curved > 0


def test_lane_graph_consistency(town: SyntheticTown, scenes: list) -> None:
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


def test_focal_futures_turn(scenes: list) -> None:
    share = np.mean([turns(s) for s in scenes])
    assert share >= 0.4


def test_map_oracle_beats_constant_velocity(scenes: list) -> None:
    cv = [trajectory_errors(constant_velocity(s), s)[1] for s in scenes]
    oracle = [trajectory_errors(map_oracle(s), s)[1] for s in scenes]
    assert np.mean(oracle) / np.mean(cv) < 0.6  # measured about 0.40 on seed 3


def test_proxies_cover_focal_futures(scenes: list) -> None:
    assert np.nanmean([proxy_coverage(s) for s in scenes]) > 0.1  # measured about 0.25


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
    from fokd_pyg.data.synthetic.routes import build_route
    from fokd_pyg.data.synthetic.traffic import DriverParams, simulate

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


def test_pickles_small_and_rebuilds_towns(town: SyntheticTown) -> None:
    import pickle

    blob = pickle.dumps(town)
    assert len(blob) < 10_000, "road networks are rebuilt in worker processes, not copied"
    assert _same(pickle.loads(blob)[11], town[11])


def _history_turns(scene) -> bool:
    """Whether the focal agent's observed track already turns (> 20 degrees between its
    first and last 0.5 s chords, both at least 1 m long)."""
    p = scene.positions[scene.focal, : scene.num_obs].astype(np.float64)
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
