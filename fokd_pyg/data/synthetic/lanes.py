"""Lane centrelines, the lane graph and Argoverse-style lane attributes of a town.

Every road gets ``lanes_forward`` + ``lanes_backward`` lanes offset from its centreline
by half a lane width per lane (right-hand traffic; lane ``k = 0`` is the innermost, next
to the centreline). All lanes of one road have the same number of ~2 m segments, so
segment ``j`` of a lane and segment ``j`` of its neighbour lie side by side.

Junctions get *connector* lanes (cubic Bezier curves) from each incoming lane to the
outgoing lanes of the other arms, labelled left / right / straight by the heading
change (more than 35 degrees is a turn). Multi-lane approaches have turn lanes: the
innermost lane takes the left turns, the outermost the right turns, and with three
lanes the innermost one is a dedicated left-turn lane. Connectors are
``is_intersection``; connectors and approach lanes of controlled (all-way stop)
junctions have ``traffic_control``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString

from fokd_pyg.data.synthetic.roads import LANE_WIDTH, RoadNetwork
from fokd_pyg.scene import TurnDirection

__all__ = ["LaneMap", "build_lane_map", "resample"]

_TURN_DEG = 35.0
_LATERAL_ACCEL = 2.0  # m/s^2 allowed in curves


@dataclass
class LaneMap:
    """The town's lanes (``K`` lanes, ``S`` segments in all).

    Attributes:
        points: per lane ``[n_k + 1, 2]`` centreline points (``n_k`` segments).
        road: ``[K]`` road index (-1 for junction connectors).
        junction: ``[K]`` junction index of a connector (-1 for road lanes).
        end_junction: ``[K]`` junction a road lane runs into (-1: terminal or connector).
        lane_index: ``[K]`` position across the road, 0 = innermost.
        is_intersection, turn_direction, traffic_control: ``[K]`` lane attributes.
        speed_limit: ``[K]`` m/s, lowered in curves.
        successors, predecessors: lane-level graph, lists of lane indices.
        left, right: ``[K]`` same-direction neighbour lane (-1 if none).
        seg_start, seg_vector: ``[S, 2]`` segments; ``seg_lane [S]``; ``first_seg [K]``.
        seg_edges: relation name -> ``[2, E]`` segment-level edges ``(segment, other)``:
            ``successor`` chains the segments of a lane and joins a lane's last segment
            to the first of each successor lane; ``predecessor`` is its reverse;
            ``right`` joins segment ``j`` of a lane to segment ``j`` of its right
            neighbour (same direction, one lane width away), ``left`` is its reverse.
        kerbs: per road side ``(parking line [P, 2], sidewalk [P, 2])`` in driving order.
    """

    points: list[np.ndarray]
    road: np.ndarray
    junction: np.ndarray
    end_junction: np.ndarray
    lane_index: np.ndarray
    is_intersection: np.ndarray
    turn_direction: np.ndarray
    traffic_control: np.ndarray
    speed_limit: np.ndarray
    successors: list[list[int]]
    predecessors: list[list[int]]
    left: np.ndarray
    right: np.ndarray
    seg_start: np.ndarray
    seg_vector: np.ndarray
    seg_lane: np.ndarray
    first_seg: np.ndarray
    seg_edges: dict[str, np.ndarray]
    kerbs: list[tuple[np.ndarray, np.ndarray]]

    @property
    def num_lanes(self) -> int:
        return len(self.points)

    def length(self, lane: int) -> float:
        return float(np.linalg.norm(np.diff(self.points[lane], axis=0), axis=1).sum())


def resample(line: np.ndarray, num_seg: int) -> np.ndarray:
    """``[num_seg + 1, 2]`` points at equal arc length along the polyline ``line``."""
    step = np.linalg.norm(np.diff(line, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    target = np.linspace(0.0, arc[-1], num_seg + 1)
    return np.stack([np.interp(target, arc, line[:, 0]), np.interp(target, arc, line[:, 1])], 1)


def _offset(line: np.ndarray, distance: float) -> np.ndarray:
    """``line`` shifted ``distance`` to its left (negative: right), same direction."""
    out = LineString(line).offset_curve(distance, quad_segs=8, join_style="round")
    if out.geom_type != "LineString" or out.is_empty:
        # A tight curve folds the offset curve: shift the points along their normals.
        tangent = np.gradient(line, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        return line + distance * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    coords = np.asarray(out.coords)
    if np.linalg.norm(coords[0] - line[0]) > np.linalg.norm(coords[-1] - line[0]):
        coords = coords[::-1]
    return coords


def _heading(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _curve_speed(points: np.ndarray, cap: float) -> float:
    """Largest speed that keeps lateral acceleration under the limit along ``points``."""
    h = np.unwrap(np.arctan2(*np.diff(points, axis=0).T[::-1]))
    if h.size < 6:
        turn = abs(h[-1] - h[0]) if h.size else 0.0
        kappa = turn / max(float(np.linalg.norm(points[-1] - points[0])), 1.0)
    else:
        kappa = float(np.abs(h[5:] - h[:-5]).max()) / 10.0  # 5 segments of ~2 m
    return float(np.clip(np.sqrt(_LATERAL_ACCEL / max(kappa, 1e-6)), 3.0, cap))


def _cubic(p0: np.ndarray, h0: float, p3: np.ndarray, h3: float, scale: float = 1.0) -> np.ndarray:
    """``[32, 2]`` cubic Bezier leaving ``p0`` at heading ``h0``, reaching ``p3`` at ``h3``.

    The handle length is the one that approximates a circular arc for the turn angle.
    """
    chord = float(np.linalg.norm(p3 - p0))
    turn = abs(_wrap(h3 - h0))
    if turn < 1e-3:
        d = chord / 3.0
    else:
        d = 4.0 / 3.0 * np.tan(turn / 4.0) * chord / (2.0 * np.sin(turn / 2.0))
    d *= scale
    p1 = p0 + d * np.array([np.cos(h0), np.sin(h0)])
    p2 = p3 - d * np.array([np.cos(h3), np.sin(h3)])
    t = np.linspace(0.0, 1.0, 32)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def _connector(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Resampled connector points from the end of lane ``pa`` to the start of lane ``pb``;
    the handles shrink until no segment folds back (no cusp)."""
    h0, h3 = _heading(pa[-2], pa[-1]), _heading(pb[0], pb[1])
    for scale in (1.0, 0.75, 0.5, 0.3):
        curve = _cubic(pa[-1], h0, pb[0], h3, scale)
        length = float(np.linalg.norm(np.diff(curve, axis=0), axis=1).sum())
        pts = resample(curve, max(2, int(round(length / 2.0))))
        if np.linalg.norm(np.diff(pts, axis=0), axis=1).min() > 0.75 * length / (len(pts) - 1):
            break
    return pts


def build_lane_map(net: RoadNetwork, segment_length: float = 2.0) -> LaneMap:
    """All lanes, connectors and lane-graph relations of ``net``."""
    rows: list[dict] = []  # one per lane: points and attributes
    arms_in: dict[int, list[tuple[int, list[int]]]] = {j: [] for j in range(len(net.junctions))}
    arms_out: dict[int, list[tuple[int, list[int]]]] = {j: [] for j in range(len(net.junctions))}
    junction_of_node = {j.node: k for k, j in enumerate(net.junctions)}
    kerbs = []
    for r, road in enumerate(net.roads):
        centre = road.centreline
        length = float(np.linalg.norm(np.diff(centre, axis=0), axis=1).sum())
        num_seg = max(2, int(round(length / segment_length)))
        for forward in (True, False):
            line = centre if forward else centre[::-1]
            count = road.lanes_forward if forward else road.lanes_backward
            to_node = road.end if forward else road.start
            from_node = road.start if forward else road.end
            ids = []
            for k in range(count):
                pts = resample(_offset(line, -(k + 0.5) * LANE_WIDTH), num_seg)
                ids.append(len(rows))
                rows.append(
                    dict(
                        points=pts,
                        road=r,
                        junction=-1,
                        end_junction=junction_of_node.get(to_node, -1),
                        lane_index=k,
                        forward=forward,
                        turn=TurnDirection.NONE,
                        speed=_curve_speed(pts, road.speed_limit),
                    )
                )
            if to_node in junction_of_node:
                arms_in[junction_of_node[to_node]].append((r, ids))
            if from_node in junction_of_node:
                arms_out[junction_of_node[from_node]].append((r, ids))
            kerb = count * LANE_WIDTH
            kerbs.append(
                (
                    resample(_offset(line, -(kerb + 1.1)), num_seg),
                    resample(_offset(line, -(kerb + 3.0)), num_seg),
                )
            )
    successors: list[list[int]] = [[] for _ in rows]
    for j, junc in enumerate(net.junctions):
        for road_in, lanes_in in arms_in[j]:
            _connect(rows, successors, j, junc.controlled, road_in, lanes_in, arms_out[j], net)
    return _finish(rows, successors, kerbs)


def _connect(
    rows: list[dict],
    successors: list[list[int]],
    junction: int,
    controlled: bool,
    road_in: int,
    lanes_in: list[int],
    arms_out: list[tuple[int, list[int]]],
    net: RoadNetwork,
) -> None:
    """Connector lanes from the incoming arm ``lanes_in`` to every other arm."""
    n_in = len(lanes_in)
    p_in = rows[lanes_in[0]]["points"]
    h_in = _heading(p_in[-2], p_in[-1])
    moves = []
    for road_out, lanes_out in arms_out:
        if road_out == road_in:
            continue  # no U-turns
        p_out = rows[lanes_out[0]]["points"]
        turn = _wrap(_heading(p_out[0], p_out[1]) - h_in)
        if abs(np.degrees(turn)) > 165:
            continue
        kind = TurnDirection.NONE
        if np.degrees(turn) > _TURN_DEG:
            kind = TurnDirection.LEFT
        elif np.degrees(turn) < -_TURN_DEG:
            kind = TurnDirection.RIGHT
        moves.append((kind, road_out, lanes_out, abs(turn)))
    has_left = any(m[0] == TurnDirection.LEFT for m in moves)
    straight_from = list(range(n_in))
    if n_in == 3 and has_left:
        straight_from = [1, 2]  # the innermost lane is a dedicated left-turn lane
    planned = []
    for kind, road_out, lanes_out, _ in moves:
        n_out = len(lanes_out)
        if n_in == 1:
            pairs = [(0, 0 if kind != TurnDirection.RIGHT else n_out - 1)]
        elif kind == TurnDirection.LEFT:
            pairs = [(0, 0)]
        elif kind == TurnDirection.RIGHT:
            pairs = [(n_in - 1, n_out - 1)]
        else:
            pairs = [(k, min(i, n_out - 1)) for i, k in enumerate(straight_from)]
        planned += [(k, m, kind, road_out, lanes_out) for k, m in pairs]
    served = {k for k, m, _, _, out in planned if _room(rows, lanes_in[k], out[m])}
    # A lane left without a move (a T-junction's middle lane, a corner with no room)
    # takes the straightest move there is.
    for k in range(n_in):
        if k in served:
            continue
        for kind, road_out, lanes_out, _ in sorted(moves, key=lambda m: m[3]):
            m = min(k, len(lanes_out) - 1)
            if _room(rows, lanes_in[k], lanes_out[m]):
                planned.append((k, m, kind, road_out, lanes_out))
                break
    for k, m, kind, road_out, lanes_out in planned:
        a, b = lanes_in[k], lanes_out[m]
        if not _room(rows, a, b):
            continue  # the lanes nearly touch (acute corner): no room for a turn
        pts = _connector(rows[a]["points"], rows[b]["points"])
        cap = min(net.roads[road_in].speed_limit, net.roads[road_out].speed_limit)
        successors[a].append(len(rows))
        successors.append([b])
        rows.append(
            dict(
                points=pts,
                road=-1,
                junction=junction,
                end_junction=-1,
                lane_index=0,
                turn=kind,
                speed=_curve_speed(pts, cap),
                controlled=controlled,
            )
        )
        if controlled:
            rows[a]["controlled"] = True


def _room(rows: list[dict], a: int, b: int) -> bool:
    """Whether lane ``a`` ends far enough (5 m) from where lane ``b`` starts for a connector."""
    return bool(np.linalg.norm(rows[b]["points"][0] - rows[a]["points"][-1]) >= 5.0)


def _finish(
    rows: list[dict], successors: list[list[int]], kerbs: list[tuple[np.ndarray, np.ndarray]]
) -> LaneMap:
    """Arrays, neighbours and segment-level edges from the per-lane rows."""
    num = len(rows)
    predecessors: list[list[int]] = [[] for _ in range(num)]
    for a, succ in enumerate(successors):
        for b in succ:
            predecessors[b].append(a)
    road = np.array([r["road"] for r in rows], np.int64)
    lane_index = np.array([r["lane_index"] for r in rows], np.int64)
    end_j = np.array([r["end_junction"] for r in rows], np.int64)
    left = np.full(num, -1, np.int64)
    right = np.full(num, -1, np.int64)
    by_side: dict[tuple[int, bool], dict[int, int]] = {}
    for i, r in enumerate(rows):
        if r["road"] >= 0:
            by_side.setdefault((r["road"], r["forward"]), {})[r["lane_index"]] = i
    for lanes in by_side.values():
        for k, i in lanes.items():
            if k + 1 in lanes:
                right[i] = lanes[k + 1]
                left[lanes[k + 1]] = i

    pts = [r["points"] for r in rows]
    num_seg = np.array([len(p) - 1 for p in pts], np.int64)
    first = np.concatenate([[0], np.cumsum(num_seg)[:-1]]).astype(np.int64)
    seg_start = np.concatenate([p[:-1] for p in pts])
    seg_vec = np.concatenate([np.diff(p, axis=0) for p in pts])
    seg_lane = np.repeat(np.arange(num), num_seg)
    inner = np.flatnonzero(np.diff(seg_lane) == 0)
    src = [inner]
    dst = [inner + 1]
    for a, succ in enumerate(successors):
        for b in succ:
            src.append(np.array([first[a] + num_seg[a] - 1]))
            dst.append(np.array([first[b]]))
    successor = np.stack([np.concatenate(src), np.concatenate(dst)]).astype(np.int64)
    lat_src, lat_dst = [], []
    for i in np.flatnonzero(right >= 0).tolist():
        j = int(right[i])
        n = min(num_seg[i], num_seg[j])
        lat_src.append(first[i] + np.arange(n))
        lat_dst.append(first[j] + np.arange(n))
    right_e = np.stack(
        [
            np.concatenate(lat_src or [np.zeros(0, np.int64)]),
            np.concatenate(lat_dst or [np.zeros(0, np.int64)]),
        ]
    ).astype(np.int64)
    return LaneMap(
        points=pts,
        road=road,
        junction=np.array([r["junction"] for r in rows], np.int64),
        end_junction=end_j,
        lane_index=lane_index,
        is_intersection=np.array([r["junction"] >= 0 for r in rows], bool),
        turn_direction=np.array([int(r["turn"]) for r in rows], np.int64),
        traffic_control=np.array([r.get("controlled", False) for r in rows], bool),
        speed_limit=np.array([r["speed"] for r in rows], float),
        successors=successors,
        predecessors=predecessors,
        left=left,
        right=right,
        seg_start=seg_start,
        seg_vector=seg_vec,
        seg_lane=seg_lane,
        first_seg=first,
        seg_edges={
            "successor": successor,
            "predecessor": successor[::-1].copy(),
            "left": right_e[::-1].copy(),
            "right": right_e,
        },
        kerbs=kerbs,
    )
