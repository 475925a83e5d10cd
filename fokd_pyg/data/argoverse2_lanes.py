"""The lane arrays of an Argoverse 2 map: its lane segments as a scene's lane fields.

:func:`lane_arrays` turns the lane segments of a local map, as
:class:`~fokd_pyg.data.argoverse2_files.LaneRecord` s sorted by map id (read from the map
json by :func:`~fokd_pyg.data.argoverse2_files.read_map_lanes`, or from av2's
``ArgoverseStaticMap`` by :func:`av2_lane_records`), into the lane fields of a
:class:`~fokd_pyg.scene.Scene`: ``L`` lanes (``lane_id`` = the index of a lane segment in
map-id order) cut into ``S`` centreline segments, and ``[L]`` int64 the map id of each
``lane_id``.

* ``lane_start [S, 2]`` / ``lane_vector [S, 2]`` float64 city XY: each lane's centreline,
  the average of its left and right boundaries, each resampled to 10 points (as
  ``ArgoverseStaticMap.get_lane_segment_centerline``), cut into its 9 segments;
  ``lane_id [S]`` int64. All lane types (vehicle, bus, bike) are kept.
* ``is_intersection [S]`` from the map; ``traffic_control [S]`` False (AV2 maps carry no
  traffic-control flag).
* ``turn_direction [S]`` from geometry (:func:`turn_direction`): the signed angle from the
  centreline's first segment vector to its last; more than ``+threshold_deg`` (default 30
  degrees, counter-clockwise) is LEFT, less than ``-threshold_deg`` RIGHT, otherwise
  NONE. Applied to every lane, in or out of an intersection.
* ``lane_edges`` (relation -> ``[2, E]`` int64 segment indices): ``successor`` joins
  consecutive segments of a lane and the last segment of a lane to the first segment of
  each successor lane present in the map; ``predecessor`` is its reverse; ``left`` /
  ``right`` join every segment of a lane to the segment of its left / right neighbour
  lane whose midpoint is nearest to its own. Relations to lanes missing from the local
  map are dropped.

A degenerate centreline (fewer than 2 points, a non-finite point, a zero-length segment)
raises :class:`~fokd_pyg.scene.SceneError` through the caller's ``error`` function.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fokd_pyg.data.argoverse1 import within_lane_edges
from fokd_pyg.data.argoverse2_files import ErrorFn, LaneRecord
from fokd_pyg.scene import TurnDirection

__all__ = ["av2_lane_arrays", "av2_lane_records", "lane_arrays", "turn_direction"]


def turn_direction(centerline: np.ndarray, threshold_deg: float = 30.0) -> TurnDirection:
    """Turn of a polyline ``[P, 2]`` (P >= 2) from the angle between its first and last
    segment vectors: > +threshold LEFT (counter-clockwise), < -threshold RIGHT, else NONE."""
    first = centerline[1] - centerline[0]
    last = centerline[-1] - centerline[-2]
    cross = first[0] * last[1] - first[1] * last[0]
    angle = np.degrees(np.arctan2(cross, float(np.dot(first, last))))
    if angle > threshold_deg:
        return TurnDirection.LEFT
    if angle < -threshold_deg:
        return TurnDirection.RIGHT
    return TurnDirection.NONE


def _side_edges(
    mid: np.ndarray, offsets: np.ndarray, counts: np.ndarray, pairs: list[tuple[int, int]]
) -> np.ndarray:
    """``[2, E]`` edges from every segment of lane ``k`` to the segment of lane ``j``
    nearest to it (by midpoint ``mid [S, 2]``), for each pair ``(k, j)`` in order."""
    if not pairs:
        return np.zeros((2, 0), np.int64)
    ks, js = (np.array(side, np.int64) for side in zip(*pairs))
    width = int(counts[0])
    if (counts == width).all():  # the usual case: one batched distance computation
        lanes = mid.reshape(len(counts), width, 2)
        dist = np.linalg.norm(lanes[ks][:, :, None] - lanes[js][:, None], axis=-1)
        src = offsets[ks][:, None] + np.arange(width)
        dst = offsets[js][:, None] + dist.argmin(axis=2)
        return np.stack([src.reshape(-1), dst.reshape(-1)]).astype(np.int64)
    parts = []
    for k, j in pairs:
        seg = np.arange(offsets[k], offsets[k] + counts[k])
        cand = np.arange(offsets[j], offsets[j] + counts[j])
        dist = np.linalg.norm(mid[seg, None] - mid[None, cand], axis=-1)
        parts.append(np.stack([seg, cand[dist.argmin(axis=1)]]).astype(np.int64))
    return np.concatenate(parts, axis=1)


def lane_arrays(
    records: list[LaneRecord], threshold_deg: float, error: ErrorFn
) -> tuple[dict[str, Any], np.ndarray]:
    """Scene lane arrays and lane-graph edges of lane records sorted by map id (see the
    module docstring), and ``[L]`` the map id of each ``lane_id``.

    Raises:
        SceneError: for the first lane whose centreline has fewer than 2 points, a
            non-finite point or a zero-length segment (field ``lane_vector``).
    """
    map_ids = np.array([r.map_id for r in records], np.int64)
    lines = [r.centerline for r in records]
    counts = np.array([line.shape[0] - 1 for line in lines], np.int64)
    bad = set(np.flatnonzero(counts < 1).tolist())
    if lines and not bad:
        points = np.concatenate(lines)
        lane_of_point = np.repeat(np.arange(len(lines)), counts + 1)
        last = np.cumsum(counts + 1) - 1  # each lane's last point
        is_start = np.ones(len(points), bool)
        is_start[last] = False
        start = points[is_start]
        vector = np.diff(points, axis=0)[is_start[:-1]]
        lane_id = lane_of_point[is_start]
        bad.update(lane_of_point[~np.isfinite(points).all(axis=1)].tolist())
        bad.update(lane_id[(vector == 0).all(axis=1)].tolist())
    if bad:
        k = min(bad)
        message = f"lane segment {map_ids[k]} (lane {k}) has a zero-length or degenerate centreline"
        raise error("lane_vector", message)
    if not lines:
        start, vector = np.zeros((0, 2)), np.zeros((0, 2))
        lane_id = np.zeros(0, np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    turn = [turn_direction(line, threshold_deg) for line in lines]

    index = {int(m): k for k, m in enumerate(map_ids)}
    cross = [
        (int(offsets[k] + counts[k] - 1), int(offsets[index[nxt]]))
        for k, record in enumerate(records)
        for nxt in record.successors
        if nxt in index
    ]
    successor = np.concatenate(
        [within_lane_edges(lane_id)["successor"], np.array(cross, np.int64).reshape(-1, 2).T],
        axis=1,
    )
    mid = start + 0.5 * vector
    sides = {
        rel: [
            (k, index[other])
            for k, record in enumerate(records)
            if (other := getattr(record, rel)) is not None and other in index
        ]
        for rel in ("left", "right")
    }
    edges = {"successor": successor, "predecessor": successor[::-1].copy()}
    edges.update({rel: _side_edges(mid, offsets, counts, pairs) for rel, pairs in sides.items()})
    arrays = {
        "lane_start": start,
        "lane_vector": vector,
        "lane_id": lane_id.astype(np.int64),
        "is_intersection": np.repeat([r.is_intersection for r in records], counts).astype(bool),
        "turn_direction": np.repeat(np.array(turn, np.int64), counts),
        "traffic_control": np.zeros(len(start), bool),
        "lane_edges": edges,
    }
    return arrays, map_ids


# --- from av2's map API (the reference) ----------------------------------------------


def av2_lane_records(avm: Any) -> list[LaneRecord]:
    """The lane segments of an ``ArgoverseStaticMap``, sorted by map id."""
    records = []
    for map_id in sorted(avm.vector_lane_segments):
        segment = avm.vector_lane_segments[map_id]
        with np.errstate(invalid="ignore", divide="ignore"):
            line = np.asarray(avm.get_lane_segment_centerline(int(map_id)), np.float64)[:, :2]
        records.append(
            LaneRecord(
                map_id=int(map_id),
                centerline=line,
                is_intersection=bool(avm.lane_is_in_intersection(int(map_id))),
                successors=tuple(int(s) for s in segment.successors),
                left=None if segment.left_neighbor_id is None else int(segment.left_neighbor_id),
                right=None if segment.right_neighbor_id is None else int(segment.right_neighbor_id),
            )
        )
    return records


def av2_lane_arrays(
    avm: Any, threshold_deg: float, error: ErrorFn
) -> tuple[dict[str, Any], np.ndarray]:
    """Lane arrays and lane-graph edges of an av2 ``ArgoverseStaticMap``."""
    return lane_arrays(av2_lane_records(avm), threshold_deg, error)
