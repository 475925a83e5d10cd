"""One synthetic scene: plan the focal agent, place traffic, simulate, cut the map.

:func:`generate_scene` is the recipe :class:`~fokd_pyg.data.synthetic.SyntheticTown`
runs per scene (see its module docstring for the steps); :class:`Town` is a road
network with its lane map and the lookup tables the recipe needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fokd_pyg.data.stats import turning_mask
from fokd_pyg.data.synthetic.lanes import LaneMap, build_lane_map
from fokd_pyg.data.synthetic.roads import RoadNetwork, build_road_network
from fokd_pyg.data.synthetic.routes import Route, build_route, polyline_route
from fokd_pyg.data.synthetic.traffic import DriverParams, simulate
from fokd_pyg.scene import AgentType, Scene

__all__ = ["ScenarioConfig", "Town", "generate_scene"]


@dataclass(frozen=True)
class ScenarioConfig:
    """Scene recipe parameters (see :class:`~fokd_pyg.data.synthetic.SyntheticTown`)."""

    historical_steps: int = 20
    future_steps: int = 30
    warmup: int = 20
    junction_share: float = 0.85
    turn_bias: float = 0.85
    sensor_range: float = 70.0
    noise: float = 0.07
    map_radius: float = 80.0


class Town:
    """One road network with its lane map and lookup tables."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.net: RoadNetwork = build_road_network(rng)
        self.lanes: LaneMap = build_lane_map(self.net)
        lm = self.lanes
        self.lane_arcs = [
            np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            for p in lm.points
        ]
        self.controlled = np.array([j.controlled for j in self.net.junctions], bool)
        self.approach = np.flatnonzero(
            (lm.end_junction >= 0) & np.array([bool(s) for s in lm.successors])
        )
        self.road_lane = lm.road >= 0
        self.seg_mid = lm.seg_start + 0.5 * lm.seg_vector
        self.point_index = np.arange(lm.seg_lane.size) - lm.first_seg[lm.seg_lane]
        self.kerb_points = np.concatenate([k[1] for k in lm.kerbs])
        self.kerb_id = np.repeat(np.arange(len(lm.kerbs)), [len(k[1]) for k in lm.kerbs])


def _plan_focal(
    cfg: ScenarioConfig, town: Town, rng: np.random.Generator, total: int
) -> tuple[Route, float, float]:
    """The focal agent's route, start speed and desired speed."""
    lm = town.lanes
    dt = 0.1
    if rng.random() < cfg.junction_share and town.approach.size:
        lane = int(rng.choice(town.approach))
        succ = np.asarray(lm.successors[lane])
        turning = succ[lm.turn_direction[succ] != 0]
        pool = turning if turning.size and rng.random() < cfg.turn_bias else succ
        conn = int(pool[int(rng.integers(len(pool)))])
        v = lm.speed_limit[lane] * rng.uniform(0.55, 1.0)
        now = (cfg.warmup + cfg.historical_steps) * dt  # seconds from the start to the current step
        v_turn = min(v, lm.speed_limit[conn])
        brake = (v * v - v_turn * v_turn) / (2 * 2.0)  # metres spent slowing to v_turn
        if town.controlled[lm.junction[conn]]:
            # Brake to a stop at the line 1.5 to 4 s before the current step, so that
            # the future holds the end of the wait and the start of the turn.
            brake = v * v / 4.0
            at = now + rng.uniform(-4.0, -1.5) - v / 2.0
        else:
            # Reach the junction between the current step and 1.5 s after it: the
            # history shows the approach only, the future the turn that the map reveals.
            at = now + rng.uniform(0.0, 1.5) - (v - v_turn) / 2.0
        before = max(brake + 3.0, v * at + brake)
        chain = [lane, conn]
        start = town.lane_arcs[lane][-1] - before
        while start < 0:
            preds = lm.predecessors[chain[0]]
            if not preds:
                start = 0.0
                break
            prev = int(preds[int(rng.integers(len(preds)))])
            chain.insert(0, prev)
            start += town.lane_arcs[prev][-1]
        point = int(np.searchsorted(town.lane_arcs[chain[0]], start))
        point = min(point, len(lm.points[chain[0]]) - 2)
    else:
        roads = np.flatnonzero(town.road_lane)
        chain = [int(rng.choice(roads))]
        point = int(rng.integers(0, len(lm.points[chain[0]]) - 1))
        v = lm.speed_limit[chain[0]] * rng.uniform(0.55, 1.0)
    need = 16.0 * total * dt + 20.0
    route = build_route(lm, town.lane_arcs, chain, point, rng, need)
    return route, float(v), float(v * rng.uniform(1.0, 1.15))


def _spawn_on(town: Town, seg: int) -> tuple[int, int]:
    return int(town.lanes.seg_lane[seg]), int(town.point_index[seg])


def _point_on(route: Route, arc: float) -> np.ndarray:
    return np.array([np.interp(arc, route.arc, route.points[:, k]) for k in (0, 1)])


def generate_scene(
    cfg: ScenarioConfig, town: Town, rng: np.random.Generator, scene_id: str
) -> Scene:
    dt = 0.1
    lm = town.lanes
    total = cfg.warmup + cfg.historical_steps + cfg.future_steps
    need = 16.0 * total * dt + 20.0
    focal_route, focal_v, focal_vdes = _plan_focal(cfg, town, rng, total)
    centre = _point_on(focal_route, focal_v * (cfg.warmup + cfg.historical_steps) * dt)
    routes = [focal_route]
    s0, v0, vdes, length = [0.0], [focal_v], [focal_vdes], [4.6]
    kinds = [AgentType.VEHICLE]
    taken = [focal_route.points[0]]

    # Traffic ahead of the focal agent on its own route (it shows where the route goes).
    for _ in range(int(rng.integers(0, 3))):
        arc = float(rng.uniform(12.0, 60.0))
        r = int(np.searchsorted(focal_route.lane_start, arc, side="right")) - 1
        lane = focal_route.lanes[r]
        if lane < 0:
            continue
        point = int(np.searchsorted(town.lane_arcs[lane], arc - focal_route.lane_offset[r]))
        point = min(point, len(lm.points[lane]) - 2)
        follow = [x for x in focal_route.lanes[r + 1 :] if x >= 0] if rng.random() < 0.6 else []
        routes.append(build_route(lm, town.lane_arcs, [lane, *follow], point, rng, need))
        taken.append(routes[-1].points[0])
        s0.append(0.0)
        v0.append(lm.speed_limit[lane] * rng.uniform(0.4, 1.0))
        vdes.append(min(15.0, lm.speed_limit[lane] * rng.uniform(0.85, 1.1)))
        length.append(4.6)
        kinds.append(AgentType.VEHICLE)

    # Vehicles and cyclists on the lanes around.
    near = np.flatnonzero(np.linalg.norm(town.seg_mid - centre, axis=1) < 75.0)
    want = int(rng.integers(8, 26))
    cand = rng.permutation(near)[: 3 * want]
    cand_pos = town.seg_mid[cand]
    close = ((cand_pos[:, None, :] - cand_pos[None]) ** 2).sum(-1) < 64.0
    blocked = (((cand_pos[:, None, :] - np.asarray(taken)[None]) ** 2).sum(-1) < 64.0).any(1)
    draws = rng.random((cand.size, 6))
    horizon = total * dt
    for c, seg in enumerate(cand.tolist()):
        if len(routes) >= want:
            break
        lane, point = _spawn_on(town, seg)
        if blocked[c] or point >= len(lm.points[lane]) - 2:
            continue
        blocked |= close[c]
        u = draws[c]
        on_road = lm.road[lane] >= 0
        cyclist = on_road and lm.right[lane] < 0 and u[0] < 0.08
        change = -1
        if not cyclist and on_road and u[1] < 0.2:
            change = int(lm.left[lane] if u[2] < 0.5 else lm.right[lane])
        limit = lm.speed_limit[lane]
        if cyclist:
            speed, desired = 3.0 + 3.0 * u[4], 4.0 + 2.5 * u[5]
        else:
            speed, desired = limit * (0.3 + 0.7 * u[4]), min(15.0, limit * (0.8 + 0.3 * u[5]))
        at = point + 3 + int(12 * u[3])
        reach = max(speed, desired) * horizon + 20.0
        routes.append(build_route(lm, town.lane_arcs, [lane], point, rng, reach, change, at))
        s0.append(0.0)
        v0.append(speed)
        vdes.append(desired)
        length.append(1.8 if cyclist else 4.6)
        kinds.append(AgentType.CYCLIST if cyclist else AgentType.VEHICLE)
    num_moving_vehicles = len(routes)

    # Pedestrians on sidewalks and parked cars at the kerb.
    kerb_near = np.unique(town.kerb_id[((town.kerb_points - centre) ** 2).sum(1) < 3600.0])
    kerb_lines = [lm.kerbs[k] for k in kerb_near.tolist()]
    for _ in range(int(rng.integers(0, 4)) if kerb_lines else 0):
        walk = kerb_lines[int(rng.integers(len(kerb_lines)))][1]
        walk = walk if rng.random() < 0.5 else walk[::-1]
        start = int(
            np.argmin(np.linalg.norm(walk - centre, axis=1) + rng.uniform(0, 40, len(walk)))
        )
        routes.append(polyline_route(walk[min(start, len(walk) - 2) :]))
        s0.append(0.0)
        speed = rng.uniform(0.8, 1.6)
        v0.append(speed)
        vdes.append(speed)
        length.append(0.5)
        kinds.append(AgentType.PEDESTRIAN)
    parked = []
    for _ in range(int(rng.integers(0, 6)) if kerb_lines else 0):
        line = kerb_lines[int(rng.integers(len(kerb_lines)))][0]
        parked.append(line[int(rng.integers(len(line)))])

    n_move = len(routes)
    kinds_arr = np.array(kinds, np.int64)
    params = DriverParams(
        s0=np.array(s0),
        v0=np.array(v0),
        v_desired=np.array(vdes),
        headway=rng.uniform(1.0, 1.8, n_move),
        accel=np.where(kinds_arr == AgentType.PEDESTRIAN, 0.8, rng.uniform(1.2, 2.5, n_move)),
        length=np.array(length),
        solid=kinds_arr != AgentType.PEDESTRIAN,
    )
    moving = simulate(routes, params, lm.speed_limit, lm.junction, town.controlled, total, dt)
    positions = moving[:, cfg.warmup :]
    t_steps = positions.shape[1]
    if parked:
        still = np.repeat(np.asarray(parked)[:, None, :], t_steps, axis=1)
        positions = np.concatenate([positions, still])
        kinds_arr = np.concatenate([kinds_arr, np.zeros(len(parked), np.int64)])
    cur = cfg.historical_steps - 1
    focal = _choose_focal(cfg, positions, num_moving_vehicles, kinds_arr, rng)
    # The AV: the moving vehicle closest to the focal agent at the current step.
    gap = np.linalg.norm(positions[:num_moving_vehicles, cur] - positions[focal, cur], axis=1)
    vehicle = kinds_arr[:num_moving_vehicles] == AgentType.VEHICLE
    vehicle[focal] = False
    av = int(np.argmin(np.where(vehicle, gap, np.inf))) if vehicle.any() else focal
    valid = np.linalg.norm(positions - positions[av][None], axis=-1) < cfg.sensor_range
    valid[focal] = True
    keep = np.flatnonzero(valid.any(axis=1))
    centre = positions[focal, cur].copy()
    positions = positions[keep] + rng.normal(0.0, cfg.noise, (keep.size, t_steps, 2))
    return _with_map(
        Scene(
            scene_id=scene_id,
            positions=positions.astype(np.float32),
            valid=valid[keep],
            agent_type=kinds_arr[keep],
            focal=int(np.searchsorted(keep, focal)),
            historical_steps=cfg.historical_steps,
            av=int(np.searchsorted(keep, av)),
            dt=dt,
            city=scene_id.split("-")[0],
        ),
        lm,
        centre,
        cfg.map_radius,
    ).validate()


def _choose_focal(
    cfg: ScenarioConfig,
    positions: np.ndarray,
    num_vehicles: int,
    kinds: np.ndarray,
    rng: np.random.Generator,
) -> int:
    """The focal agent: with probability ``turn_bias`` a vehicle near the planned one
    (index 0) whose (noise-free) future turns, else the planned one."""
    if rng.random() >= cfg.turn_bias:
        return 0
    cur = cfg.historical_steps - 1
    near = np.linalg.norm(positions[:num_vehicles, cur] - positions[0, cur], axis=1) < 40.0
    near &= kinds[:num_vehicles] == AgentType.VEHICLE
    steps = positions.shape[1]
    mask = turning_mask(
        positions[:num_vehicles], np.ones((num_vehicles, steps), bool), cfg.historical_steps
    )
    turning = np.flatnonzero(near & mask)
    return int(turning[int(rng.integers(turning.size))]) if turning.size else 0


def _with_map(scene: Scene, lm: LaneMap, centre: np.ndarray, radius: float) -> Scene:
    """``scene`` with the whole lanes that come within ``radius`` of ``centre``."""
    close = np.linalg.norm(lm.seg_start - centre, axis=1) < radius
    lane_keep = np.zeros(lm.num_lanes, bool)
    lane_keep[lm.seg_lane[close]] = True
    seg_keep = lane_keep[lm.seg_lane]
    remap = np.cumsum(seg_keep) - 1
    lane_remap = np.cumsum(lane_keep) - 1
    seg_lane = lm.seg_lane[seg_keep]
    scene.lane_start = lm.seg_start[seg_keep].astype(np.float32)
    scene.lane_vector = lm.seg_vector[seg_keep].astype(np.float32)
    scene.lane_id = lane_remap[seg_lane].astype(np.int64)
    scene.is_intersection = lm.is_intersection[seg_lane]
    scene.turn_direction = lm.turn_direction[seg_lane].astype(np.int64)
    scene.traffic_control = lm.traffic_control[seg_lane]
    edges = {}
    for rel, e in lm.seg_edges.items():
        ok = seg_keep[e[0]] & seg_keep[e[1]]
        edges[rel] = remap[e[:, ok]].astype(np.int64)
    scene.lane_edges = edges
    return scene
