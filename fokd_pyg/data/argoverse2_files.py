"""Argoverse 2 scenario files read directly: the tracks parquet with pyarrow, the map json
with :mod:`json`; no ``av2`` package needed.

:func:`read_tracks` turns ``scenario_<id>.parquet`` (one row per track and time step) into
dense arrays, vectorised over the rows: tracks sorted by track id (the order ``av2``'s
loader returns them in), each track's object type and category from its first row, as
``av2`` takes them. :func:`read_map_lanes` turns the ``lane_segments`` of
``log_map_archive_<id>.json`` into :class:`LaneRecord` s whose centreline is the mean of
the left and right boundaries, each resampled to 10 points evenly spaced along its 3-D
chord length (:func:`resample_polyline`): the centreline ``av2``'s
``ArgoverseStaticMap.get_lane_segment_centerline`` computes, to the last bit. A boundary
of a single point (a cul-de-sac) pairs that point with every point of the other
boundary. Lane and lane-mark types are not read (the library has no field for them).

Bad input raises :class:`~fokd_pyg.scene.SceneError` through the caller's ``error``
function, which fixes the scene and the file: an unreadable parquet, a missing column or
one of the wrong type, no rows, a null value (a null position is read as NaN, which the
scene's validation rejects), an unknown object type or track category, a step out of
range or twice for one track, a focal id with no track; an unreadable map json or one
without the expected keys.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.scene import AgentType, SceneError

__all__ = [
    "AV2_AGENT_TYPES",
    "CENTERLINE_POINTS",
    "LaneRecord",
    "Tracks",
    "check_parquet_schema",
    "midpoint_centerline",
    "read_map_lanes",
    "read_tracks",
    "resample_polyline",
]

#: Builds the error for a field (the scene and the file are fixed by the caller).
ErrorFn = Callable[[str, str], SceneError]

#: Points of every interpolated lane centreline (as ``av2``'s ``NUM_CENTERLINE_INTERP_PTS``).
CENTERLINE_POINTS = 10

#: av2 ``ObjectType`` value -> :class:`AgentType`.
AV2_AGENT_TYPES: dict[str, AgentType] = {
    "vehicle": AgentType.VEHICLE,
    "pedestrian": AgentType.PEDESTRIAN,
    **dict.fromkeys(("motorcyclist", "cyclist"), AgentType.CYCLIST),
    "bus": AgentType.BUS,
    **dict.fromkeys(
        ("static", "background", "construction", "riderless_bicycle"), AgentType.STATIC
    ),
    "unknown": AgentType.UNKNOWN,
}

#: av2 ``TrackCategory`` codes: 0 fragment, 1 unscored, 2 scored, 3 focal.
TRACK_CATEGORIES = range(4)

#: parquet column -> the kind of arrow type it must have.
PARQUET_SCHEMA: dict[str, str] = {
    **dict.fromkeys(("observed",), "bool"),
    **dict.fromkeys(("track_id", "object_type", "scenario_id", "focal_track_id", "city"), "string"),
    **dict.fromkeys(("object_category", "timestep", "num_timestamps"), "integer"),
    **dict.fromkeys(
        ("position_x", "position_y", "heading", "velocity_x", "velocity_y"), "floating"
    ),
    **dict.fromkeys(("start_timestamp", "end_timestamp"), "number"),
}

_READ_COLUMNS = (
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "scenario_id",
    "focal_track_id",
    "city",
)


def check_parquet_schema(schema: Any, rows: int, error: ErrorFn) -> None:
    """Columns, their arrow types and the row count of a scenario parquet.

    Args:
        schema: its ``pyarrow.Schema``.
        rows: its number of rows.
        error: builds the :class:`SceneError` for a field.
    """
    import pyarrow as pa

    kinds = {
        "bool": pa.types.is_boolean,
        "string": lambda t: pa.types.is_string(t) or pa.types.is_large_string(t),
        "integer": pa.types.is_integer,
        "floating": pa.types.is_floating,
        "number": lambda t: pa.types.is_integer(t) or pa.types.is_floating(t),
    }
    for name, kind in PARQUET_SCHEMA.items():
        if name not in schema.names:
            raise error(name, f"missing column in the scenario parquet (has {schema.names})")
        arrow_type = schema.field(name).type
        if not kinds[kind](arrow_type):
            raise error(name, f"expected a {kind} column, got {arrow_type}")
    if rows == 0:
        raise error("positions", "empty scene: the parquet has no track rows")


@dataclass(frozen=True)
class Tracks:
    """The tracks of one scenario parquet as dense arrays (``N`` tracks, ``T`` steps).

    Attributes:
        scenario_id: the ``scenario_id`` of its first row.
        city: the ``city`` of its first row.
        track_ids: ``[N]`` track ids, sorted.
        positions: ``[N, T, 2]`` float64 city XY at each row's ``timestep`` (0 elsewhere).
        valid: ``[N, T]`` bool, where a row exists.
        agent_type: ``[N]`` int64 :class:`AgentType` of each track's object type.
        category: ``[N]`` int64 av2 ``TrackCategory`` code of each track.
        focal: index of the track whose id is ``focal_track_id``.
        av: index of the track ``"AV"``, or None.
    """

    scenario_id: str
    city: str
    track_ids: list[str]
    positions: np.ndarray
    valid: np.ndarray
    agent_type: np.ndarray
    category: np.ndarray
    focal: int
    av: int | None


def _codes(column: Any) -> tuple[list[str], np.ndarray]:
    """``(sorted distinct values, [R] index of each row's value in them)`` of a string
    column, through a dictionary encoding (no Python string per row)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if not pa.types.is_dictionary(array.type):
        array = pc.dictionary_encode(array)
    values = [str(v) for v in array.dictionary.to_pylist()]
    order = sorted(range(len(values)), key=values.__getitem__)
    rank = np.empty(len(values), np.int64)
    rank[order] = np.arange(len(values))
    names = [values[i] for i in order]
    # equal strings in one dictionary (possible after combining chunks) share one rank
    distinct = sorted(set(names))
    if len(distinct) != len(names):
        rank = np.array([distinct.index(values[i]) for i in range(len(values))], np.int64)
        names = distinct
    return names, rank[array.indices.to_numpy(zero_copy_only=False)]


def read_tracks(path: str | Path, num_steps: int, error: ErrorFn) -> Tracks:
    """Read a scenario parquet into :class:`Tracks` (see the module docstring)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        file = pq.ParquetFile(path)
        check_parquet_schema(file.schema_arrow, file.metadata.num_rows, error)
        table = file.read(columns=list(_READ_COLUMNS), use_threads=False)
    except (OSError, pa.ArrowException) as exc:
        raise error("<file>", f"unreadable parquet ({type(exc).__name__}: {exc})") from exc
    for name in _READ_COLUMNS:  # a null position is NaN, as pandas reads it
        if table.column(name).null_count and not name.startswith("position_"):
            raise error(name, f"{table.column(name).null_count} rows without a value (null)")
    ids, track = _codes(table.column("track_id"))
    step = table.column("timestep").to_numpy().astype(np.int64)
    bad = np.flatnonzero((step < 0) | (step >= num_steps))
    if bad.size:
        row = bad[0]
        message = f"track {ids[track[row]]}: step {step[row]} not in [0, {num_steps})"
        raise error("timestep", message)
    cell = track * num_steps + step
    counts = np.bincount(cell, minlength=len(ids) * num_steps)
    if (counts > 1).any():
        a, t = divmod(int(np.flatnonzero(counts > 1)[0]), num_steps)
        raise error("timestep", f"track {ids[a]}: two states at step {t}")
    xy = [
        table.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        for c in ("position_x", "position_y")
    ]
    positions = np.zeros((len(ids), num_steps, 2), np.float64)
    positions.reshape(-1, 2)[cell] = np.stack(xy, axis=1)
    valid = (counts > 0).reshape(len(ids), num_steps)
    first = np.unique(track, return_index=True)[1]  # each track's first row
    agent_type = np.empty(len(ids), np.int64)
    for a, value in enumerate(table.column("object_type").take(first).to_pylist()):
        if value not in AV2_AGENT_TYPES:
            raise error("object_type", f"track {ids[a]}: unknown object type {value!r}")
        agent_type[a] = AV2_AGENT_TYPES[value]
    category = table.column("object_category").take(first).to_numpy().astype(np.int64)
    unknown = np.flatnonzero(~np.isin(category, TRACK_CATEGORIES))
    if unknown.size:
        a = int(unknown[0])
        raise error("object_category", f"track {ids[a]}: unknown track category {category[a]}")
    focal_id = str(table.column("focal_track_id")[0].as_py())
    if focal_id not in ids:
        raise error("focal_track_id", f"no track with the focal id {focal_id!r}")
    return Tracks(
        scenario_id=str(table.column("scenario_id")[0].as_py()),
        city=str(table.column("city")[0].as_py()),
        track_ids=ids,
        positions=positions,
        valid=valid,
        agent_type=agent_type,
        category=category,
        focal=ids.index(focal_id),
        av=ids.index("AV") if "AV" in ids else None,
    )


@dataclass(frozen=True)
class LaneRecord:
    """One lane segment of an Argoverse 2 map.

    Attributes:
        map_id: its id in the map.
        centerline: ``[P, 2]`` float64 city XY (P = 10 but for cul-de-sacs; NaN where a
            boundary has coincident end points, which the caller rejects).
        is_intersection: whether it lies in an intersection.
        successors: map ids of the segments it leads to (some may be outside the map).
        left: map id of its left neighbour, or None.
        right: map id of its right neighbour, or None.
    """

    map_id: int
    centerline: np.ndarray
    is_intersection: bool
    successors: tuple[int, ...]
    left: int | None
    right: int | None


def resample_polyline(points: np.ndarray, count: int) -> np.ndarray:
    """``count`` points evenly spaced in chord length along a polyline ``[M, D]`` (M >= 2).

    Point ``i`` lies at the fraction ``i / (count - 1)`` of the total length, interpolated
    linearly on the polyline segment that holds it (the first segment for fraction 0, the
    last for 1). A zero-length first or last segment, or a zero-length polyline, gives
    NaN (with numpy's warnings silenced).
    """
    n = points.shape[0]
    fraction = np.linspace(0.0, 1.0, count)
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = np.linalg.norm(np.diff(points, axis=0), axis=1)
        chord = chord / np.sum(chord)
        arc = np.zeros(n)
        arc[1:] = np.cumsum(chord)
        seg = np.searchsorted(arc, fraction, side="right")  # arc[seg - 1] <= f < arc[seg]
        seg[(seg <= 0) | (fraction <= 0)] = 1
        seg[(seg >= n) | (fraction >= 1)] = n - 1
        along = np.divide(fraction - arc[seg - 1], chord[seg - 1])
        return points[seg - 1] + (points[seg] - points[seg - 1]) * along[:, None]


def resample_polylines(polylines: list[np.ndarray], count: int) -> np.ndarray:
    """:func:`resample_polyline` of many polylines ``[M_b, D]`` (each M_b >= 2) at once:
    ``[B, count, D]``, the same values to the last bit (the same operations, batched:
    the cumulative lengths of a polyline are summed along its own row)."""
    sizes = np.array([line.shape[0] for line in polylines])
    b, width = len(polylines), int(sizes.max())
    padded = np.zeros((b, width, polylines[0].shape[1]))
    inside = np.arange(width) < sizes[:, None]  # [B, width]
    padded[inside] = np.concatenate(polylines)
    fraction = np.linspace(0.0, 1.0, count)
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = np.linalg.norm(np.diff(padded, axis=1), axis=2)  # [B, width - 1]
        chord[~inside[:, 1:]] = 0.0
        total = np.empty(b)
        for n in np.unique(sizes):  # a row's own length: the summation order of np.sum
            rows = np.flatnonzero(sizes == n)
            total[rows] = np.sum(chord[rows, : n - 1], axis=1)
        chord = chord / total[:, None]
        arc = np.zeros((b, width))
        arc[:, 1:] = np.cumsum(chord, axis=1)
        arc[~inside] = np.inf
        seg = (arc[:, :, None] <= fraction).sum(axis=1)  # [B, count], as searchsorted
        seg[(seg <= 0) | (fraction <= 0)] = 1
        last = np.broadcast_to(sizes[:, None] - 1, seg.shape)
        end = (seg >= sizes[:, None]) | (fraction >= 1)
        seg[end] = last[end]
        rows = np.arange(b)[:, None]
        along = np.divide(fraction - arc[rows, seg - 1], chord[rows, seg - 1])
        before, after = padded[rows, seg - 1], padded[rows, seg]
        return before + (after - before) * along[..., None]


def midpoint_centerline(
    left: np.ndarray, right: np.ndarray, count: int = CENTERLINE_POINTS
) -> np.ndarray:
    """``[P, 2]`` centreline between lane boundaries ``left [M, 3]`` and ``right [K, 3]``:
    the mean of both resampled to ``count`` points, or, when one boundary is a single
    point, the midpoints between it and each point of the other (P = that one's length)."""
    if left.shape[0] == 1:
        return ((np.tile(left, (right.shape[0], 1)) + right) / 2.0)[:, :2]
    if right.shape[0] == 1:
        return ((np.tile(right, (left.shape[0], 1)) + left) / 2.0)[:, :2]
    return ((resample_polyline(left, count) + resample_polyline(right, count)) / 2.0)[:, :2]


def _boundary(points: list[dict[str, float]]) -> np.ndarray:
    if not points:
        raise ValueError("empty lane boundary")
    return np.array([(p["x"], p["y"], p["z"]) for p in points], np.float64)


def _neighbour(value: Any) -> int | None:
    return None if value is None else int(value)


def _centerlines(lefts: list[np.ndarray], rights: list[np.ndarray]) -> list[np.ndarray]:
    """:func:`midpoint_centerline` of every lane, the usual two-sided ones batched."""
    lines: list[np.ndarray | None] = [None] * len(lefts)
    usual = [i for i, (a, b) in enumerate(zip(lefts, rights)) if len(a) > 1 and len(b) > 1]
    if usual:
        both = resample_polylines([lefts[i] for i in usual] + [rights[i] for i in usual], 10)
        mid = ((both[: len(usual)] + both[len(usual) :]) / 2.0)[..., :2]
        for row, i in enumerate(usual):
            lines[i] = mid[row]
    for i, line in enumerate(lines):
        if line is None:
            lines[i] = midpoint_centerline(lefts[i], rights[i])
    return [line for line in lines if line is not None]


def read_map_lanes(path: str | Path, error: ErrorFn) -> list[LaneRecord]:
    """The lane segments of a map json, sorted by map id (see the module docstring)."""
    try:
        data = json.loads(Path(path).read_bytes())
        lanes = sorted(data["lane_segments"].values(), key=lambda lane: int(lane["id"]))
        lefts = [_boundary(lane["left_lane_boundary"]) for lane in lanes]
        rights = [_boundary(lane["right_lane_boundary"]) for lane in lanes]
        records = [
            LaneRecord(
                map_id=int(lane["id"]),
                centerline=line,
                is_intersection=bool(lane["is_intersection"]),
                successors=tuple(int(s) for s in lane["successors"]),
                left=_neighbour(lane["left_neighbor_id"]),
                right=_neighbour(lane["right_neighbor_id"]),
            )
            for lane, line in zip(lanes, _centerlines(lefts, rights))
        ]
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
        raise error("<map>", f"could not read the map ({type(exc).__name__}: {exc})") from exc
    return records
