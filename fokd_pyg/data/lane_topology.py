"""Lane connectivity rebuilt from centreline geometry, for sources whose maps lack it.

Argoverse 1 mini (:mod:`fokd_pyg.data.argoverse1`) stores lane centreline segments but
no lane graph. :func:`rebuild_lane_edges` recovers one from the geometry alone, with
the same relations and segment-level conventions as the map-based sources
(:mod:`fokd_pyg.data.argoverse1_raw`, :mod:`fokd_pyg.data.argoverse2`).

Inputs are a scene's segments: ``lane_start [S, 2]``, ``lane_vector [S, 2]`` and
``lane_id [S]`` (a lane's segments contiguous and in driving order).

Successors (:func:`successor_pairs`)
    Lane ``b`` succeeds lane ``a`` (``a != b``) when the end of ``a``'s last segment and
    the start of ``b``'s first segment lie within ``tolerance`` (1 cm) of each other.
    In the Argoverse maps a lane begins exactly where the lane before it ends, so the
    distance is zero up to float32 rounding; a lane whose successor lies outside the
    scene's map cut gets none.

Left / right neighbours (:func:`neighbour_pairs`)
    Every segment ``i`` of lane ``a`` (midpoint ``m``, unit direction ``u``, left normal
    ``n``) is compared with the segments ``j`` of the other lanes whose bounding boxes
    come within reach (:func:`box_candidates` finds them). It *sees* lane ``b`` on its
    left (right) when some segment ``j`` of ``b``

    * runs parallel: the angle between ``u`` and ``j``'s direction is at most
      ``heading_tol_deg``, or antiparallel (within the same tolerance of 180 degrees)
      when ``opposite`` is True;
    * lies beside ``m``: the foot of the perpendicular from ``m`` onto segment ``j``
      falls on the segment (within ``longitudinal_slack`` metres of its ends);
    * at a lateral offset ``(foot - m) . n`` of ``+offset`` (left) or ``-offset``
      (right) with ``min_offset <= offset <= max_offset``, a band around one lane width.

    The *support* of ``b`` on that side is the summed length of ``a``'s segments that see
    it. Lane ``b`` is ``a``'s left (right) neighbour when its support is at least
    ``min_share`` of the shorter of the two lanes; among several such lanes on a side the
    one with the largest support wins (ties: the lower lane number), so a lane has at
    most one neighbour per side, as in the maps. :class:`NeighbourRule` holds the
    parameters and their defaults.
    Antiparallel neighbours are only ever left neighbours: in right-hand traffic the
    oncoming lane lies to the left, and both Argoverse maps record it as the
    ``l_neighbor_id`` (two opposing lanes name each other as left neighbour).

Segment-level edges (:func:`lane_pair_edges`, :func:`side_edges`)
    ``successor`` chains the segments of each lane and joins the last segment of a lane
    to the first segment of each successor lane; ``predecessor`` is its reverse;
    ``left`` / ``right`` join every segment of a lane to the segment of its neighbour lane
    whose midpoint is nearest (the first such segment on a tie; the rule of
    :mod:`fokd_pyg.data.argoverse2_lanes`). Edges are
    sorted by (source, target) and free of duplicates.

:func:`edge_scores` compares rebuilt lane-level pairs with true ones (precision, recall).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "NeighbourRule",
    "TOPOLOGY_VERSION",
    "box_candidates",
    "edge_scores",
    "lane_pair_edges",
    "lane_pairs",
    "lane_ranges",
    "neighbour_pairs",
    "rebuild_lane_edges",
    "side_edges",
    "successor_pairs",
]

#: Version of the rebuild rules (part of a source's cache key); bump on any change.
TOPOLOGY_VERSION = 1


@dataclass(frozen=True)
class NeighbourRule:
    """Parameters of the left / right neighbour rule (see the module docstring).

    Attributes:
        heading_tol_deg: Largest angle between two segments that counts as parallel.
        min_offset: Smallest lateral offset of a neighbour lane [m].
        max_offset: Largest lateral offset of a neighbour lane [m].
        longitudinal_slack: How far beyond a segment's ends the perpendicular foot may
            fall [m] (bridges the kinks of a polyline).
        min_share: Smallest support, as a share of the shorter lane's length.
        opposite: Also accept antiparallel lanes as left neighbours.
    """

    heading_tol_deg: float = 15.0
    min_offset: float = 1.5
    max_offset: float = 5.0
    longitudinal_slack: float = 0.5
    min_share: float = 0.7
    opposite: bool = True


def lane_ranges(lane_id: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first, stop)``: ``[K]`` first segment and one past the last segment of each run
    of equal ``lane_id`` (the lanes, in order of appearance)."""
    lane_id = np.asarray(lane_id)
    if lane_id.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    first = np.flatnonzero(np.r_[True, lane_id[1:] != lane_id[:-1]]).astype(np.int64)
    stop = np.r_[first[1:], lane_id.size].astype(np.int64)
    return first, stop


def successor_pairs(
    lane_start: np.ndarray,
    lane_vector: np.ndarray,
    lane_id: np.ndarray,
    tolerance: float = 0.01,
) -> np.ndarray:
    """``[2, P]`` int64 lane-level pairs ``(a, b)``: lane ``b`` starts where ``a`` ends.

    Lanes are numbered by :func:`lane_ranges` (order of appearance). A pair needs the end
    of ``a``'s last segment within ``tolerance`` metres of the start of ``b``'s first
    segment, and ``a != b``.
    """
    first, stop = lane_ranges(lane_id)
    if first.size < 2:
        return np.zeros((2, 0), np.int64)
    start = np.asarray(lane_start, np.float64)[first]
    last = stop - 1
    end = np.asarray(lane_start, np.float64)[last] + np.asarray(lane_vector, np.float64)[last]
    # sort the start points by x, then test only those within tolerance in x
    order = np.argsort(start[:, 0], kind="stable")
    xs = start[order, 0]
    lo = np.searchsorted(xs, end[:, 0] - tolerance, side="left")
    hi = np.searchsorted(xs, end[:, 0] + tolerance, side="right")
    counts = hi - lo
    src = np.repeat(np.arange(first.size), counts)
    pos = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + lo[src]
    dst = order[pos]
    close = np.linalg.norm(end[src] - start[dst], axis=1) <= tolerance
    close &= src != dst
    pairs = np.stack([src[close], dst[close]]).astype(np.int64)
    return _unique_pairs(pairs)


def _segment_frame(
    lane_start: np.ndarray, lane_vector: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    start = np.asarray(lane_start, np.float64)
    vec = np.asarray(lane_vector, np.float64)
    length = np.linalg.norm(vec, axis=1)
    unit = vec / np.maximum(length, 1e-12)[:, None]
    return start, vec, length, unit


def box_candidates(
    lo: np.ndarray, hi: np.ndarray, centre: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Every pair ``(i, j)`` whose closed boxes meet: the square ``centre[i] +- reach`` and
    the box ``[lo[j], hi[j]]`` (the pairs of an ``STRtree`` box query, in another order).

    A box meeting the square has its ``lo`` in ``[centre - reach - widest, centre +
    reach]`` on each axis (``widest``: the largest box side on that axis). The boxes are
    bucketed in columns of a quarter of that window's x width and sorted by (column,
    ``lo`` y): query ``i`` scans the y window in the five columns its x window overlaps,
    then tests the x extent and the upper y bound exactly.

    Args:
        lo, hi: ``[S, 2]`` lower and upper corners of the boxes.
        centre: ``[Q, 2]`` square centres.
        reach: half the square's side.

    Returns:
        ``(i, j)``: ``[P]`` int64 query and box indices.
    """
    if lo.shape[0] == 0 or centre.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    wide = (hi - lo).max(axis=0)
    columns = 4
    width = (2 * reach + float(wide[0])) / columns
    origin = np.minimum(lo.min(axis=0), centre.min(axis=0) - reach - wide)
    # one sort key: column * span + y, with span above any y window's extent
    span = float(max(lo[:, 1].max(), centre[:, 1].max()) - origin[1]) + 2 * reach + 1.0
    key = np.floor((lo[:, 0] - origin[0]) / width) * span + (lo[:, 1] - origin[1])
    order = np.argsort(key, kind="stable")
    key = key[order]
    lo_x, hi_x, hi_y = lo[order, 0], hi[order, 0], hi[order, 1]
    col = np.floor((centre[:, 0] - reach - float(wide[0]) - origin[0]) / width)
    y_lo = centre[:, 1] - reach - float(wide[1]) - origin[1]
    y_hi = centre[:, 1] + reach - origin[1]
    i_parts, j_parts = [], []
    for c in range(columns + 1):
        first = np.searchsorted(key, (col + c) * span + y_lo, side="left")
        stop = np.searchsorted(key, (col + c) * span + y_hi, side="right")
        counts = stop - first
        i_parts.append(np.repeat(np.arange(centre.shape[0], dtype=np.int64), counts))
        j_parts.append(_ranges(first, counts))
    i, pos = np.concatenate(i_parts), np.concatenate(j_parts)
    cx, cy = centre[i, 0], centre[i, 1]
    meet = (lo_x[pos] <= cx + reach) & (hi_x[pos] >= cx - reach) & (hi_y[pos] >= cy - reach)
    return i[meet], order[pos[meet]]


def neighbour_pairs(
    lane_start: np.ndarray,
    lane_vector: np.ndarray,
    lane_id: np.ndarray,
    rule: NeighbourRule | None = None,
) -> dict[str, np.ndarray]:
    """Lane-level left / right neighbours by the geometric rule of the module docstring.

    Returns:
        ``{"left": [2, P], "right": [2, Q]}`` int64 pairs ``(a, b)``: lane ``b`` is the
        left (right) neighbour of lane ``a``; lanes numbered by :func:`lane_ranges`.
    """
    rule = rule or NeighbourRule()
    first, stop = lane_ranges(lane_id)
    num_lanes = first.size
    empty = {"left": np.zeros((2, 0), np.int64), "right": np.zeros((2, 0), np.int64)}
    if num_lanes < 2:
        return empty
    start, vec, length, unit = _segment_frame(lane_start, lane_vector)
    seg_lane = np.repeat(np.arange(num_lanes), stop - first)
    mid = start + 0.5 * vec
    lane_len = np.add.reduceat(length, first)
    # candidate pairs: segment j's bounding box within reach of segment i's midpoint (the
    # conditions below are then tested exactly), on another lane
    end = start + vec
    reach = rule.max_offset + rule.longitudinal_slack
    i, j = box_candidates(np.minimum(start, end), np.maximum(start, end), mid, reach)
    # the tests on 1-D gathers (x and y apart), cheapest first
    other = seg_lane[i] != seg_lane[j]
    i, j = i[other], j[other]
    ux, uy = unit[:, 0].copy(), unit[:, 1].copy()
    cos = ux[i] * ux[j] + uy[i] * uy[j]
    cos_tol = float(np.cos(np.radians(rule.heading_tol_deg)))
    aligned = (cos >= cos_tol) | ((cos <= -cos_tol) if rule.opposite else False)
    i, j, parallel = i[aligned], j[aligned], cos[aligned] >= cos_tol
    sx, sy, vx, vy = start[j, 0], start[j, 1], vec[j, 0], vec[j, 1]
    mx, my, lj = mid[i, 0], mid[i, 1], length[j]
    t = ((mx - sx) * vx + (my - sy) * vy) / np.maximum(lj**2, 1e-24)
    slack = rule.longitudinal_slack / np.maximum(lj, 1e-12)
    foot = np.clip(t, 0.0, 1.0)
    off_x, off_y = sx + foot * vx - mx, sy + foot * vy - my  # to the foot
    lateral = ux[i] * off_y - uy[i] * off_x  # along the left normal
    beside = (t >= -slack) & (t <= 1.0 + slack)
    beside &= (np.abs(lateral) >= rule.min_offset) & (np.abs(lateral) <= rule.max_offset)
    left = beside & (lateral > 0)  # parallel, or antiparallel when rule.opposite
    right = beside & (lateral < 0) & parallel
    hit = left | right
    if not hit.any():
        return empty
    # each own segment counts once per (lane, side) it sees
    seen = np.unique((i[hit] * num_lanes + seg_lane[j[hit]]) * 2 + right[hit])
    seg, rest = np.divmod(seen, num_lanes * 2)
    fb, fs = np.divmod(rest, 2)
    fa, fl = seg_lane[seg], length[seg]
    flat = (fa * num_lanes + fb) * 2 + fs
    keys, inverse = np.unique(flat, return_inverse=True)
    support = np.bincount(inverse, weights=fl)
    ka, rest = np.divmod(keys, num_lanes * 2)
    kb, ks = np.divmod(rest, 2)
    enough = support >= rule.min_share * np.minimum(lane_len[ka], lane_len[kb]) - 1e-9
    ka, kb, ks, support = ka[enough], kb[enough], ks[enough], support[enough]
    out = {}
    for side, name in ((0, "left"), (1, "right")):
        m = ks == side
        sa, sb, sup = ka[m], kb[m], support[m]
        # the best-supported lane per (a, side); ties go to the lower lane index
        order = np.lexsort((sb, -sup, sa))
        sa, sb = sa[order], sb[order]
        keep = np.r_[True, sa[1:] != sa[:-1]] if sa.size else np.zeros(0, bool)
        out[name] = np.stack([sa[keep], sb[keep]]).astype(np.int64)
    return out


def _unique_pairs(pairs: np.ndarray) -> np.ndarray:
    """``[2, P]`` pairs sorted by (source, target), duplicates removed."""
    pairs = np.asarray(pairs, np.int64)
    if pairs.shape[1] == 0:
        return pairs
    base = int(pairs.max()) + 1
    key = np.unique(pairs[0] * base + pairs[1])
    return np.stack(np.divmod(key, base)).astype(np.int64)


def side_edges(
    lane_start: np.ndarray,
    lane_vector: np.ndarray,
    lane_id: np.ndarray,
    pairs: np.ndarray,
) -> np.ndarray:
    """``[2, E]`` segment edges for lane-level neighbour ``pairs`` ``[2, P]``: every segment
    of lane ``a`` to the segment of lane ``b`` whose midpoint is nearest to its own."""
    first, stop = lane_ranges(lane_id)
    pairs = np.asarray(pairs, np.int64).reshape(2, -1)
    if pairs.shape[1] == 0:
        return np.zeros((2, 0), np.int64)
    mid = np.asarray(lane_start, np.float64) + 0.5 * np.asarray(lane_vector, np.float64)
    a, b = pairs
    size_a, size_b = stop[a] - first[a], stop[b] - first[b]
    own = _ranges(first[a], size_a)  # every segment of every source lane
    pair = np.repeat(np.arange(a.size), size_a)
    count = size_b[pair]
    cand = _ranges(first[b][pair], count)  # every segment of its neighbour lane
    dist = np.linalg.norm(mid[np.repeat(own, count)] - mid[cand], axis=1)
    group = np.repeat(np.arange(own.size), count)
    offsets = np.r_[0, np.cumsum(count)[:-1]]
    best = dist == np.repeat(np.minimum.reduceat(dist, offsets), count)
    first_best = np.flatnonzero(best)
    _, pick = np.unique(group[first_best], return_index=True)  # the first nearest one
    return _unique_pairs(np.stack([own, cand[first_best[pick]]]))


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``concatenate([arange(s, s + c) for s, c in zip(starts, counts)])``, vectorised."""
    total = int(counts.sum())
    shift = np.repeat(np.asarray(starts, np.int64) - (np.cumsum(counts) - counts), counts)
    return shift + np.arange(total, dtype=np.int64)


def lane_pair_edges(
    lane_start: np.ndarray,
    lane_vector: np.ndarray,
    lane_id: np.ndarray,
    successors: np.ndarray,
    left: np.ndarray | None = None,
    right: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Segment-level ``lane_edges`` from lane-level pairs (see the module docstring).

    Args:
        lane_start, lane_vector, lane_id: the scene's segments.
        successors: ``[2, P]`` lane pairs ``(a, b)``, ``b`` follows ``a``.
        left, right: ``[2, Q]`` lane pairs ``(a, b)``, ``b`` is ``a``'s left / right
            neighbour; None leaves the relation out.

    Returns:
        ``successor`` and ``predecessor`` (always), ``left`` / ``right`` (when given), each
        ``[2, E]`` int64 segment indices.
    """
    first, stop = lane_ranges(lane_id)
    within = np.flatnonzero(np.asarray(lane_id)[1:] == np.asarray(lane_id)[:-1])
    succ = np.asarray(successors, np.int64).reshape(2, -1)
    between = np.stack([stop[succ[0]] - 1, first[succ[1]]])
    successor = _unique_pairs(np.concatenate([np.stack([within, within + 1]), between], axis=1))
    edges = {"successor": successor, "predecessor": _unique_pairs(successor[::-1])}
    for name, pairs in (("left", left), ("right", right)):
        if pairs is not None:
            edges[name] = side_edges(lane_start, lane_vector, lane_id, pairs)
    return edges


def rebuild_lane_edges(
    lane_start: np.ndarray,
    lane_vector: np.ndarray,
    lane_id: np.ndarray,
    tolerance: float = 0.01,
    rule: NeighbourRule | None = None,
) -> dict[str, np.ndarray]:
    """All four ``lane_edges`` relations of a scene rebuilt from its segments' geometry.

    Args:
        lane_start, lane_vector, lane_id: ``[S, 2]``, ``[S, 2]``, ``[S]`` segments.
        tolerance: successor end-to-start distance [m].
        rule: the neighbour rule (default :class:`NeighbourRule()`).

    Returns:
        ``{"successor", "predecessor", "left", "right"}`` -> ``[2, E]`` int64.
    """
    succ = successor_pairs(lane_start, lane_vector, lane_id, tolerance)
    sides = neighbour_pairs(lane_start, lane_vector, lane_id, rule)
    return lane_pair_edges(lane_start, lane_vector, lane_id, succ, sides["left"], sides["right"])


def lane_pairs(edges: np.ndarray, lane_id: np.ndarray) -> np.ndarray:
    """``[2, P]`` unique lane-level pairs ``(a, b)`` (lanes numbered by :func:`lane_ranges`)
    of segment edges ``[2, E]``, without pairs inside one lane."""
    first, stop = lane_ranges(lane_id)
    seg_lane = np.repeat(np.arange(first.size), stop - first)
    edges = np.asarray(edges, np.int64).reshape(2, -1)
    pairs = seg_lane[edges]
    return _unique_pairs(pairs[:, pairs[0] != pairs[1]])


def edge_scores(predicted: np.ndarray, true: np.ndarray) -> tuple[int, int, int]:
    """``(true positives, predicted, true)`` counts of two ``[2, P]`` pair sets."""
    p = {tuple(x) for x in np.asarray(predicted).T.tolist()}
    t = {tuple(x) for x in np.asarray(true).T.tolist()}
    return len(p & t), len(p), len(t)
