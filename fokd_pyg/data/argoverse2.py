"""Argoverse 2 motion-forecasting scenarios, read through the ``av2`` package (extra ``av2``).

A scenario folder ``<id>/`` holds ``scenario_<id>.parquet`` (tracks) and
``log_map_archive_<id>.json`` (its local vector map). The parquet is read with
``av2.datasets.motion_forecasting.scenario_serialization.load_argoverse_scenario_parquet``
and the map with ``av2.map.map_api.ArgoverseStaticMap.from_json``.

Agents (``N`` tracks, in the order av2 returns them, i.e. sorted by track id):

* ``positions [N, 110, 2]`` float64 city XY at each state's ``timestep``; ``valid`` where
  a state exists. ``num_obs = 50``, ``dt = 0.1``. A test-split scenario (50 steps) gets
  an all-unobserved future.
* ``agent_type`` from the track's object type: vehicle -> VEHICLE, pedestrian ->
  PEDESTRIAN, motorcyclist / cyclist -> CYCLIST, bus -> BUS, static / background /
  construction / riderless_bicycle -> STATIC, unknown -> UNKNOWN.
* ``focal`` = the track whose id is ``focal_track_id``; ``av`` = the track ``"AV"``.
* Track ids and categories (:class:`~av2.datasets.motion_forecasting.data_schema.TrackCategory`
  codes, 0 fragment .. 3 focal) have no place in :class:`Scene`; :func:`load_scenario`
  returns them beside the scene in an :class:`Av2Scenario`.

Lanes (every lane segment of the map, sorted by map id; ``lane_id`` = that index):

* centreline from ``ArgoverseStaticMap.get_lane_segment_centerline`` (the average of the
  left and right boundaries, each resampled to 10 points), cut into 9 segments
  ``lane_start`` / ``lane_vector``; all lane types (vehicle, bus, bike) are kept.
* ``is_intersection`` from the map; ``traffic_control`` False (AV2 maps carry no
  traffic-control flag).
* ``turn_direction`` from geometry (:func:`turn_direction`): the signed angle from the
  centreline's first segment vector to its last; more than ``+turn_threshold_deg``
  (default 30 degrees, counter-clockwise) is LEFT, less than ``-turn_threshold_deg`` RIGHT,
  otherwise NONE. Applied to every lane, in or out of an intersection.
* ``lane_edges``: ``successor`` joins consecutive segments of a lane and the last segment
  of a lane to the first segment of each successor lane present in the map;
  ``predecessor`` is its reverse; ``left`` / ``right`` join every segment of a lane to
  the segment of its left / right neighbour lane whose midpoint is nearest to its own.
  Relations to lanes missing from the local map are dropped.

Bad input raises :class:`~fokd_pyg.scene.SceneError` naming the field, the scene
(``f"av2-{id}"``) and the file: a parquet of the wrong schema (missing column or wrong
column type), an empty one, unknown object types, NaN / infinite positions, a focal track
that is missing or unobserved at step 49, a degenerate (zero-length) lane segment.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.data.argoverse1 import within_lane_edges
from fokd_pyg.files import files_fingerprint
from fokd_pyg.scene import AgentType, Scene, SceneError, TurnDirection

__all__ = ["AV2_AGENT_TYPES", "Argoverse2", "Av2Scenario", "load_scenario", "turn_direction"]

NUM_OBS = 50
NUM_STEPS = 110

#: Builds the error for a field (the scene and the file are fixed).
ErrorFn = Callable[[str, str], SceneError]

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

#: parquet column -> the kind of arrow type it must have.
_SCHEMA: dict[str, str] = {
    **dict.fromkeys(("observed",), "bool"),
    **dict.fromkeys(("track_id", "object_type", "scenario_id", "focal_track_id", "city"), "string"),
    **dict.fromkeys(("object_category", "timestep", "num_timestamps"), "integer"),
    **dict.fromkeys(
        ("position_x", "position_y", "heading", "velocity_x", "velocity_y"), "floating"
    ),
    **dict.fromkeys(("start_timestamp", "end_timestamp"), "number"),
}


def _require_av2() -> None:
    try:
        import av2  # noqa: F401
    except ImportError as exc:
        raise ImportError(
            "Argoverse 2 sources need the av2 package: pip install 'fokd-pyg[av2]'"
        ) from exc


#: av2 ``TrackCategory`` codes of the tracks the benchmark scores (scored, focal).
SCORED_CATEGORIES = (2, 3)


@dataclass
class Av2Scenario:
    """A loaded scenario: the scene plus what :class:`Scene` has no field for.

    Attributes:
        scene: the validated scene.
        track_ids: ``[N]`` av2 track id of every agent.
        category: ``[N]`` int64 av2 ``TrackCategory`` code of every agent.
        map_lane_ids: ``[num lane segments of the map]`` int64 map id of each ``lane_id``.
    """

    scene: Scene
    track_ids: list[str]
    category: np.ndarray
    map_lane_ids: np.ndarray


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


def _check_parquet(path: Path, error: ErrorFn) -> None:
    """Schema and row count of a scenario parquet, before av2 reads it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
        rows = pq.read_metadata(path).num_rows
    except (OSError, pa.ArrowException) as exc:
        raise error("<file>", f"unreadable parquet ({type(exc).__name__}: {exc})") from exc
    kinds = {
        "bool": pa.types.is_boolean,
        "string": lambda t: pa.types.is_string(t) or pa.types.is_large_string(t),
        "integer": pa.types.is_integer,
        "floating": pa.types.is_floating,
        "number": lambda t: pa.types.is_integer(t) or pa.types.is_floating(t),
    }
    for name, kind in _SCHEMA.items():
        if name not in schema.names:
            raise error(name, f"missing column in the scenario parquet (has {schema.names})")
        arrow_type = schema.field(name).type
        if not kinds[kind](arrow_type):
            raise error(name, f"expected a {kind} column, got {arrow_type}")
    if rows == 0:
        raise error("positions", "empty scene: the parquet has no track rows")


def _tracks(
    scenario: Any, num_steps: int, error: ErrorFn
) -> tuple[dict[str, Any], list[str], np.ndarray]:
    """Scene fields of the scenario's tracks, the track ids and ``[N]`` categories."""
    n = len(scenario.tracks)
    positions = np.zeros((n, num_steps, 2), np.float64)
    valid = np.zeros((n, num_steps), bool)
    types = np.empty(n, np.int64)
    category = np.empty(n, np.int64)
    ids: list[str] = []
    for a, track in enumerate(scenario.tracks):
        ids.append(str(track.track_id))
        types[a] = AV2_AGENT_TYPES[track.object_type.value]
        category[a] = int(track.category.value)
        for state in track.object_states:
            t = int(state.timestep)
            if not 0 <= t < num_steps:
                raise error("timestep", f"track {track.track_id}: step {t} not in [0, {num_steps})")
            if valid[a, t]:
                raise error("timestep", f"track {track.track_id}: two states at step {t}")
            positions[a, t] = state.position
            valid[a, t] = True
    focal_id = str(scenario.focal_track_id)
    if focal_id not in ids:
        raise error("focal_track_id", f"no track with the focal id {focal_id!r}")
    arrays = {
        "positions": positions,
        "valid": valid,
        "agent_type": types,
        "focal": ids.index(focal_id),
        "av": ids.index("AV") if "AV" in ids else None,
    }
    return arrays, ids, category


def _cat(
    parts: list[np.ndarray], empty: tuple[int, ...], dtype: Any = np.float64, axis: int = 0
) -> np.ndarray:
    return np.concatenate(parts, axis=axis) if parts else np.zeros(empty, dtype)


def _lanes(avm: Any, threshold_deg: float, error: ErrorFn) -> tuple[dict[str, Any], np.ndarray]:
    """Lane-segment arrays and lane-graph edges of a static map (see the module docstring)."""
    map_ids = np.array(sorted(avm.vector_lane_segments), np.int64)
    index = {int(m): k for k, m in enumerate(map_ids)}
    starts, vectors, lane, inter, turn = [], [], [], [], []
    offsets: list[int] = []
    total = 0
    for k, map_id in enumerate(map_ids):
        with np.errstate(invalid="ignore", divide="ignore"):
            line = np.asarray(avm.get_lane_segment_centerline(int(map_id)), np.float64)[:, :2]
        vec = np.diff(line, axis=0)
        if line.shape[0] < 2 or not np.isfinite(line).all() or (vec == 0).all(axis=1).any():
            raise error(
                "lane_vector",
                f"lane segment {map_id} (lane {k}) has a zero-length or degenerate centreline",
            )
        offsets.append(total)
        total += vec.shape[0]
        starts.append(line[:-1])
        vectors.append(vec)
        lane.append(np.full(vec.shape[0], k, np.int64))
        inter.append(np.full(vec.shape[0], bool(avm.lane_is_in_intersection(int(map_id)))))
        turn.append(np.full(vec.shape[0], turn_direction(line, threshold_deg), np.int64))
    lane_id, start, vector = _cat(lane, (0,), np.int64), _cat(starts, (0, 2)), _cat(vectors, (0, 2))
    mid = start + 0.5 * vector

    succ = [within_lane_edges(lane_id)["successor"]]
    side: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    for k, map_id in enumerate(map_ids):
        seg = np.arange(offsets[k], offsets[k] + vectors[k].shape[0])
        segment = avm.vector_lane_segments[int(map_id)]
        for nxt in segment.successors:
            if int(nxt) in index:
                succ.append(np.array([[seg[-1]], [offsets[index[int(nxt)]]]], np.int64))
        for rel, other in (
            ("left", segment.left_neighbor_id),
            ("right", segment.right_neighbor_id),
        ):
            if other is None or int(other) not in index:
                continue
            j = index[int(other)]
            cand = np.arange(offsets[j], offsets[j] + vectors[j].shape[0])
            dist = np.linalg.norm(mid[seg, None] - mid[None, cand], axis=-1)
            side[rel].append(np.stack([seg, cand[dist.argmin(axis=1)]]).astype(np.int64))
    successor = np.concatenate(succ, axis=1)
    edges = {"successor": successor, "predecessor": successor[::-1].copy()}
    edges.update({rel: _cat(parts, (2, 0), np.int64, axis=1) for rel, parts in side.items()})
    arrays = {
        "lane_start": start,
        "lane_vector": vector,
        "lane_id": lane_id,
        "is_intersection": _cat(inter, (0,), bool),
        "turn_direction": _cat(turn, (0,), np.int64),
        "traffic_control": np.zeros(total, bool),
        "lane_edges": edges,
    }
    return arrays, map_ids


def load_scenario(
    parquet: str | os.PathLike[str],
    map_json: str | os.PathLike[str],
    turn_threshold_deg: float = 30.0,
    num_steps: int = NUM_STEPS,
    num_obs: int = NUM_OBS,
) -> Av2Scenario:
    """Read one Argoverse 2 scenario and its map into a validated scene.

    Args:
        parquet: ``scenario_<id>.parquet``.
        map_json: ``log_map_archive_<id>.json``.
        turn_threshold_deg: heading change that makes a lane a left / right turn.
        num_steps: steps of the scene (110 = 11 s at 10 Hz).
        num_obs: observed steps.

    Raises:
        SceneError: naming the field, the scene and the file (parquet or map json).
        ImportError: when av2 is not installed.
    """
    _require_av2()
    from av2.datasets.motion_forecasting.scenario_serialization import (
        load_argoverse_scenario_parquet,
    )
    from av2.map.map_api import ArgoverseStaticMap

    parquet, map_json = Path(parquet), Path(map_json)
    sid = "av2-" + parquet.stem.removeprefix("scenario_")

    def parquet_error(field_name: str, message: str) -> SceneError:
        return SceneError(sid, field_name, message, str(parquet))

    def map_error(field_name: str, message: str) -> SceneError:
        return SceneError(sid, field_name, message, str(map_json))

    if not parquet.is_file():
        raise parquet_error("<file>", "scenario parquet not found")
    _check_parquet(parquet, parquet_error)
    try:
        scenario = load_argoverse_scenario_parquet(parquet)
    except ValueError as exc:
        field = "object_category" if "TrackCategory" in str(exc) else "object_type"
        raise parquet_error(field, f"av2 rejected the value: {exc}") from exc
    except (KeyError, IndexError) as exc:
        raise parquet_error("<file>", f"av2 could not read the scenario: {exc!r}") from exc
    sid = f"av2-{scenario.scenario_id}"
    tracks, ids, category = _tracks(scenario, num_steps, parquet_error)

    if not map_json.is_file():
        raise map_error("<map>", "map json not found")
    try:
        avm = ArgoverseStaticMap.from_json(map_json)
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise map_error(
            "<map>", f"av2 could not read the map ({type(exc).__name__}: {exc})"
        ) from exc
    lanes, map_ids = _lanes(avm, turn_threshold_deg, map_error)

    scene = Scene(
        scene_id=sid,
        scored=np.isin(category, SCORED_CATEGORIES),
        num_obs=num_obs,
        dt=0.1,
        city=str(scenario.city_name),
        source=str(parquet),
        **tracks,
        **lanes,
    )
    return Av2Scenario(scene.validate(), ids, category, map_ids)


class Argoverse2:
    """Argoverse 2 scenario folders as a :class:`SceneSource` (see the module docstring).

    Args:
        root: a folder of scenario folders ``<id>/scenario_<id>.parquet`` (+ map json),
            or one scenario folder.
        turn_threshold_deg: heading change that makes a lane a left / right turn.
    """

    def __init__(self, root: str | os.PathLike[str], turn_threshold_deg: float = 30.0) -> None:
        _require_av2()
        root_path = Path(root)
        if not root_path.is_dir():
            raise FileNotFoundError(f"Argoverse 2 folder not found: {root_path}")
        files = sorted(root_path.glob("scenario_*.parquet")) or sorted(
            root_path.glob("*/scenario_*.parquet")
        )
        if not files:
            raise FileNotFoundError(f"no scenario_<id>.parquet in {root_path} or its subfolders")
        self.root = root_path.resolve()
        self.files = [f.resolve() for f in files]
        self.turn_threshold_deg = turn_threshold_deg
        self.name = f"av2-{self.root.name}"

    @staticmethod
    def map_path(parquet: Path) -> Path:
        """The map json beside a scenario parquet."""
        log_id = parquet.stem.removeprefix("scenario_")
        return parquet.with_name(f"log_map_archive_{log_id}.json")

    def __len__(self) -> int:
        return len(self.files)

    def scenario(self, index: int) -> Av2Scenario:
        """Scene ``index`` with its track ids, categories and map lane ids."""
        parquet = self.files[index]
        return load_scenario(parquet, self.map_path(parquet), self.turn_threshold_deg)

    def __getitem__(self, index: int) -> Scene:
        return self.scenario(index).scene

    def cache_key(self) -> dict[str, Any]:
        inputs = [f for parquet in self.files for f in (parquet, self.map_path(parquet))]
        fingerprint = files_fingerprint(inputs, self.root)
        return {
            "kind": "av2",
            "path": str(self.root),
            "scenarios": len(self.files),
            "fingerprint": fingerprint,
            "turn_threshold_deg": self.turn_threshold_deg,
        }

    def __repr__(self) -> str:
        return f"Argoverse2({str(self.root)!r})"
