"""Road networks of the synthetic town: junctions, curved roads, exits (shapely).

A town is a jittered grid of junctions joined by roads. Some grid edges are dropped, so
junctions have 3 or 4 arms, and the jitter plus curved centrelines make the arm angles
irregular. Junctions on the border get extra *exit* roads that lead out of the town to
terminal nodes (where traffic enters and leaves).

Every road is stored as its centreline from the boundary of its start junction to the
boundary of its end junction (terminals have no junction area), with a number of lanes
in each direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, Point

__all__ = ["LANE_WIDTH", "Junction", "Road", "RoadNetwork", "build_road_network"]

#: Lane width in metres.
LANE_WIDTH: float = 3.5
#: Smallest angle between two arms of one junction, degrees.
_MIN_ARM_ANGLE: float = 40.0


@dataclass
class Road:
    """A two-way road between two nodes.

    Attributes:
        start: Node index where the centreline begins.
        end: Node index where it ends.
        centreline: ``[P, 2]`` polyline, trimmed to the junction boundaries.
        lanes_forward: Lanes driving start -> end (right of the centreline).
        lanes_backward: Lanes driving end -> start.
        speed_limit: m/s.
    """

    start: int
    end: int
    centreline: np.ndarray
    lanes_forward: int
    lanes_backward: int
    speed_limit: float


@dataclass
class Junction:
    """A junction node: position, arms (road indices), controlled (all-way stop) or not."""

    node: int
    position: np.ndarray
    roads: list[int] = field(default_factory=list)
    controlled: bool = False
    radius: float = 10.0


@dataclass
class RoadNetwork:
    """Nodes ``[M, 2]``, roads and junctions (``junctions[k].node`` indexes ``nodes``)."""

    nodes: np.ndarray
    roads: list[Road]
    junctions: list[Junction]
    terminals: list[int]

    def arm_counts(self) -> list[int]:
        """Number of arms of every junction."""
        return [len(j.roads) for j in self.junctions]


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, num: int = 48) -> np.ndarray:
    """Quadratic Bezier ``[num, 2]`` from ``p0`` to ``p2`` with control point ``p1``."""
    t = np.linspace(0.0, 1.0, num)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def _grid_edges(rows: int, cols: int) -> list[tuple[int, int]]:
    edges = []
    for r in range(rows):
        for c in range(cols):
            k = r * cols + c
            if c + 1 < cols:
                edges.append((k, k + 1))
            if r + 1 < rows:
                edges.append((k, k + cols))
    return edges


def _connected(num: int, edges: list[tuple[int, int]]) -> bool:
    adj: list[list[int]] = [[] for _ in range(num)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen, stack = {0}, [0]
    while stack:
        for nb in adj[stack.pop()]:
            if nb not in seen:
                seen.add(nb)
                stack.append(nb)
    return len(seen) == num


def _arm_directions(node: np.ndarray, lines: list[np.ndarray], starts: list[bool]) -> np.ndarray:
    """Unit directions ``[A]`` (angles) leaving ``node`` along each line, 12 m out."""
    angles = []
    for line, at_start in zip(lines, starts, strict=True):
        pts = line if at_start else line[::-1]
        d = np.linalg.norm(pts - node, axis=1)
        far = pts[min(int(np.searchsorted(d, 12.0)), len(pts) - 1)]
        angles.append(np.arctan2(far[1] - node[1], far[0] - node[0]))
    return np.asarray(angles)


def _min_gap_deg(angles: np.ndarray) -> float:
    a = np.sort(np.mod(angles, 2 * np.pi))
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
    return float(np.degrees(gaps.min()))


def build_road_network(
    rng: np.random.Generator,
    rows: int = 3,
    cols: int = 3,
    spacing: float = 110.0,
    jitter: float = 22.0,
    exit_length: float = 130.0,
    max_tries: int = 50,
) -> RoadNetwork:
    """A random town (see the module docstring); retried until every junction has 3 or 4
    arms with at least 40 degrees between neighbouring arms, and both kinds occur."""
    for _ in range(max_tries):
        net = _try_network(rng, rows, cols, spacing, jitter, exit_length)
        if net is not None:
            return net
    raise RuntimeError("could not build a road network; relax the junction constraints")


def _try_network(
    rng: np.random.Generator,
    rows: int,
    cols: int,
    spacing: float,
    jitter: float,
    exit_length: float,
) -> RoadNetwork | None:
    num = rows * cols
    rc = np.array([(r, c) for r in range(rows) for c in range(cols)], float)
    grid = rc[:, ::-1] * spacing + rng.uniform(-jitter, jitter, (num, 2))
    edges = _grid_edges(rows, cols)
    degree = np.zeros(num, int)
    for a, b in edges:
        degree[a] += 1
        degree[b] += 1
    # Exits on the border bring border junctions to 3 or 4 arms.
    exits: list[tuple[int, np.ndarray]] = []
    for k in range(num):
        r, c = rc[k]
        outward = []
        if r == 0:
            outward.append(np.array([0.0, -1.0]))
        if r == rows - 1:
            outward.append(np.array([0.0, 1.0]))
        if c == 0:
            outward.append(np.array([-1.0, 0.0]))
        if c == cols - 1:
            outward.append(np.array([1.0, 0.0]))
        want = int(rng.integers(3, 5)) - degree[k]
        if not outward or want <= 0:
            continue
        if want == 1 and len(outward) == 2:  # corner with one exit: go diagonally out
            outward = [(outward[0] + outward[1]) / np.sqrt(2.0)]
        for d in outward[:want]:
            ang = np.arctan2(d[1], d[0]) + rng.uniform(-0.35, 0.35)
            exits.append((k, np.array([np.cos(ang), np.sin(ang)])))
            degree[k] += 1
    # Drop some inner edges (keeping every junction at >= 3 arms and the town connected).
    for e in rng.permutation(len(edges))[: len(edges) // 3].tolist():
        a, b = _grid_edges(rows, cols)[e]
        if (a, b) not in edges:
            continue
        if degree[a] > 3 and degree[b] > 3:
            trial = [x for x in edges if x != (a, b)]
            if _connected(num, trial):
                edges = trial
                degree[a] -= 1
                degree[b] -= 1
    if degree.min() < 3 or not (degree == 3).any() or not (degree == 4).any():
        return None

    nodes = [p for p in grid]
    lines: list[np.ndarray] = []
    ends: list[tuple[int, int]] = []
    for a, b in edges:
        pa, pb = grid[a], grid[b]
        vec = pb - pa
        normal = np.array([-vec[1], vec[0]]) / np.linalg.norm(vec)
        bulge = rng.uniform(-0.22, 0.22) * np.linalg.norm(vec) if rng.random() < 0.5 else 0.0
        lines.append(_bezier(pa, (pa + pb) / 2 + normal * bulge, pb))
        ends.append((a, b))
    terminals = []
    for k, d in exits:
        end = grid[k] + d * exit_length
        nodes.append(end)
        terminals.append(len(nodes) - 1)
        side = np.array([-d[1], d[0]]) * rng.uniform(-0.15, 0.15) * exit_length
        lines.append(_bezier(grid[k], grid[k] + d * exit_length / 2 + side, end))
        ends.append((k, len(nodes) - 1))
    nodes_arr = np.asarray(nodes)

    lanes = [(int(rng.integers(1, 4)), int(rng.integers(1, 4))) for _ in lines]
    for i in range(len(ends)):
        if rng.random() < 0.6:  # most roads are symmetric
            lanes[i] = (lanes[i][0], lanes[i][0])
    junctions = []
    for k in range(num):
        arms = [i for i, (a, b) in enumerate(ends) if k in (a, b)]
        angles = _arm_directions(grid[k], [lines[i] for i in arms], [ends[i][0] == k for i in arms])
        if _min_gap_deg(angles) < _MIN_ARM_ANGLE:
            return None
        widest = max(max(lanes[i]) for i in arms)
        junctions.append(
            Junction(
                node=k,
                position=grid[k],
                roads=arms,
                controlled=bool(rng.random() < 0.4),
                radius=5.0 + LANE_WIDTH * widest,
            )
        )
    radius_of = {j.node: j.radius for j in junctions}
    roads = []
    for i, (a, b) in enumerate(ends):
        trimmed = _trim(
            lines[i], grid[a], radius_of.get(a, 0.0), nodes_arr[b], radius_of.get(b, 0.0)
        )
        if trimmed is None:
            return None
        roads.append(
            Road(
                start=a,
                end=b,
                centreline=trimmed,
                lanes_forward=lanes[i][0],
                lanes_backward=lanes[i][1],
                speed_limit=float(rng.choice([11.0, 13.0, 15.0])),
            )
        )
    return RoadNetwork(nodes=nodes_arr, roads=roads, junctions=junctions, terminals=terminals)


def _trim(
    line: np.ndarray, pa: np.ndarray, ra: float, pb: np.ndarray, rb: float
) -> np.ndarray | None:
    """The part of ``line`` outside the junction discs of radius ``ra`` / ``rb``."""
    geom = LineString(line)
    for p, r in ((pa, ra), (pb, rb)):
        if r > 0:
            geom = geom.difference(Point(p).buffer(r, quad_segs=16))
    if geom.geom_type != "LineString" or geom.length < 25.0:
        return None
    coords = np.asarray(shapely.get_coordinates(geom))
    # Keep the original orientation (difference can reverse it).
    if np.linalg.norm(coords[0] - pa) > np.linalg.norm(coords[-1] - pa):
        coords = coords[::-1]
    return coords
