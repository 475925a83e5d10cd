"""Agent routes through the lane graph: polylines with the lane each point lies on.

A route starts at a point of a lane, follows forced lanes (the focal agent's planned
branch) and then random successors until it is long enough. An optional lane change
blends smoothly from the start lane into its left or right neighbour (segments of
neighbouring lanes lie side by side, so the blend pairs points by index). A route that
reaches the edge of the town continues straight ("leaves the map").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fokd_pyg.data.synthetic.lanes import LaneMap

__all__ = ["Route", "build_route", "polyline_route"]

_EXTENSION = 400.0


@dataclass
class Route:
    """An agent's path.

    Attributes:
        points: ``[P, 2]`` polyline.
        arc: ``[P]`` arc length from the start.
        lanes: lane index per route piece (-1: off the lane graph).
        lane_start: ``[R]`` route arc where each piece begins.
        lane_end: ``[R]`` route arc where it ends.
        lane_offset: ``[R]`` route arc of the piece's lane arc 0 (route arc = offset + lane arc).
    """

    points: np.ndarray
    arc: np.ndarray
    lanes: list[int]
    lane_start: list[float]
    lane_end: list[float]
    lane_offset: list[float]

    @property
    def length(self) -> float:
        return float(self.arc[-1])


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def polyline_route(points: np.ndarray) -> Route:
    """A route along a plain polyline (sidewalks), off the lane graph."""
    arc = _arc(points)
    return Route(points, arc, [-1], [0.0], [float(arc[-1])], [0.0])


def build_route(
    lane_map: LaneMap,
    lane_arcs: list[np.ndarray],
    lanes: list[int],
    start_point: int,
    rng: np.random.Generator,
    min_length: float,
    change_to: int = -1,
    change_at: int = 0,
) -> Route:
    """Route from point ``start_point`` of ``lanes[0]`` along the forced ``lanes``, then
    random successors until ``min_length`` metres; ``change_to`` is a neighbour of
    ``lanes[0]`` to change into, blending over points ``change_at .. change_at + 12``."""
    pieces: list[np.ndarray] = []
    arcs: list[np.ndarray] = []  # route arc of every point of a piece
    piece_lane: list[int] = []
    piece_lane_arc0: list[float] = []  # lane arc at the piece's first point
    first = lanes[0]
    pts, first_arc = lane_map.points[first], lane_arcs[first]
    if change_to >= 0 and change_at + 13 < len(pts) and change_at > start_point:
        end = change_at + 12
        other = lane_map.points[change_to]
        w = np.linspace(0.0, 1.0, end - change_at + 1)
        w = (w * w * (3 - 2 * w))[:, None]
        pieces.append(pts[start_point:change_at])
        arcs.append(first_arc[start_point:change_at] - first_arc[start_point])
        blend = (1 - w) * pts[change_at : end + 1] + w * other[change_at : end + 1]
        blend = np.concatenate([pts[change_at - 1 : change_at], blend])
        blend_arc = arcs[0][-1] + _arc(blend)[1:]
        other_arc = lane_arcs[change_to]
        pieces.append(np.concatenate([blend[1:], other[end + 1 :]]))
        arcs.append(
            np.concatenate([blend_arc, blend_arc[-1] + other_arc[end + 1 :] - other_arc[end]])
        )
        piece_lane += [first, change_to]
        piece_lane_arc0 += [float(first_arc[start_point]), float(other_arc[change_at])]
        current = change_to
    else:
        pieces.append(pts[start_point:])
        arcs.append(first_arc[start_point:] - first_arc[start_point])
        piece_lane.append(first)
        piece_lane_arc0.append(float(first_arc[start_point]))
        current = first
    total = float(arcs[-1][-1])
    forced = list(lanes[1:])
    while total < min_length:
        if forced:
            nxt = forced.pop(0)
        else:
            succ = lane_map.successors[current]
            if not succ:
                break
            nxt = int(succ[int(rng.integers(len(succ)))])
        pieces.append(lane_map.points[nxt][1:])
        arcs.append(total + lane_arcs[nxt][1:])
        piece_lane.append(nxt)
        piece_lane_arc0.append(float(lane_arcs[nxt][1]))
        total = float(arcs[-1][-1])
        current = nxt
    if total < min_length or not lane_map.successors[current]:
        last = pieces[-1] if len(pieces[-1]) >= 2 else np.concatenate(pieces)
        direction = last[-1] - last[-2]
        direction /= np.linalg.norm(direction)
        steps = np.arange(1, int(_EXTENSION / 10) + 1) * 10.0
        pieces.append(last[-1] + steps[:, None] * direction)
        arcs.append(total + steps)
        piece_lane.append(-1)
        piece_lane_arc0.append(0.0)
    starts, ends, offsets = [], [], []
    prev_end = 0.0
    for piece_arc, lane_arc0 in zip(arcs, piece_lane_arc0, strict=True):
        starts.append(prev_end)
        prev_end = float(piece_arc[-1])
        ends.append(prev_end)
        offsets.append(float(piece_arc[0]) - lane_arc0)
    return Route(np.concatenate(pieces), np.concatenate(arcs), piece_lane, starts, ends, offsets)
