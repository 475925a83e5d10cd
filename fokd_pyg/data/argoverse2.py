"""Argoverse 2 motion-forecasting scenarios as scenes.

A scenario folder ``<id>/`` holds ``scenario_<id>.parquet`` (tracks) and
``log_map_archive_<id>.json`` (its local vector map). By default both are read directly,
the parquet with pyarrow and the map with :mod:`json`
(:mod:`fokd_pyg.data.argoverse2_files`; its speed against ``av2``'s loaders is
measured by ``benchmarks/bench_data.py --only av2``); ``reader="av2"`` reads them with ``av2``'s
``scenario_serialization.load_argoverse_scenario_parquet`` and
``map_api.ArgoverseStaticMap.from_json`` (extra ``av2``), the reference the direct
reader is tested against: both give equal scenes, array for array.

Agents (``N`` tracks, sorted by track id, the order av2 returns them in):

* ``positions [N, 110, 2]`` float64 city XY at each state's ``timestep``; ``valid`` where
  a state exists. ``historical_steps = 50``, ``dt = 0.1``. A test-split scenario (50 steps) gets
  an all-unobserved future.
* ``agent_type`` from the track's object type: vehicle -> VEHICLE, pedestrian ->
  PEDESTRIAN, motorcyclist / cyclist -> CYCLIST, bus -> BUS, static / background /
  construction / riderless_bicycle -> STATIC, unknown -> UNKNOWN.
* ``focal`` = the track whose id is ``focal_track_id``; ``av`` = the track ``"AV"``.
* Track ids and categories (av2 ``TrackCategory`` codes, 0 fragment .. 3 focal) have no
  place in :class:`Scene`; :func:`load_scenario` returns them beside the scene in an
  :class:`Av2Scenario`.

Lanes: every lane segment of the map, sorted by map id (``lane_id`` = that index), its
centreline cut into 9 segments, with intersection flags, turn directions from the
geometry (``turn_threshold_deg``, 30 degrees by default) and the successor / predecessor /
left / right lane graph; the arrays and their rules are in
:mod:`fokd_pyg.data.argoverse2_lanes`.

Bad input raises :class:`~fokd_pyg.scene.SceneError` naming the field, the scene
(``f"av2-{id}"``) and the file: a parquet of the wrong schema (missing column or wrong
column type), an empty one, unknown object types, NaN / infinite positions, a focal track
that is missing or unobserved at step 49, a degenerate (zero-length) lane segment, a map
json that cannot be read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.data.argoverse2_files import (
    AV2_AGENT_TYPES,
    ErrorFn,
    check_parquet_schema,
    read_map_lanes,
    read_tracks,
)
from fokd_pyg.data.argoverse2_lanes import av2_lane_records, lane_arrays
from fokd_pyg.files import files_fingerprint
from fokd_pyg.scene import Scene, SceneError

__all__ = [
    "AV2_AGENT_TYPES",
    "READERS",
    "Argoverse2",
    "Av2Scenario",
    "load_scenario",
]

NUM_OBS = 50
NUM_STEPS = 110

#: ``reader`` values: the direct pyarrow / json reader, or av2's loaders (the reference).
READERS = ("direct", "av2")

#: av2 ``TrackCategory`` codes of the tracks the benchmark scores (scored, focal).
SCORED_CATEGORIES = (2, 3)


def _require_av2() -> None:
    try:
        import av2  # noqa: F401
    except ImportError as exc:
        raise ImportError(
            "reading Argoverse 2 with reader='av2' needs the av2 package: "
            "pip install 'fokd-pyg[av2]' (the default reader='direct' does not)"
        ) from exc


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


# --- through av2 (the reference) -----------------------------------------------------


def _check_parquet(path: Path, error: ErrorFn) -> None:
    """Schema and row count of a scenario parquet, before av2 reads it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
        rows = pq.read_metadata(path).num_rows
    except (OSError, pa.ArrowException) as exc:
        raise error("<file>", f"unreadable parquet ({type(exc).__name__}: {exc})") from exc
    check_parquet_schema(schema, rows, error)


def _tracks(
    scenario: Any, num_steps: int, error: ErrorFn
) -> tuple[dict[str, Any], list[str], np.ndarray]:
    """Scene fields of an av2 scenario's tracks, the track ids and ``[N]`` categories."""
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


def _read_av2(parquet: Path, map_json: Path, sid: str, num_steps: int) -> tuple[Any, ...]:
    """``(tracks, ids, category, lane records, scenario id, city)`` through av2."""
    _require_av2()
    from av2.datasets.motion_forecasting.scenario_serialization import (
        load_argoverse_scenario_parquet,
    )
    from av2.map.map_api import ArgoverseStaticMap

    def parquet_error(field_name: str, message: str) -> SceneError:
        return SceneError(sid, field_name, message, str(parquet))

    _check_parquet(parquet, parquet_error)
    try:
        scenario = load_argoverse_scenario_parquet(parquet)
    except ValueError as exc:
        field = "object_category" if "TrackCategory" in str(exc) else "object_type"
        raise parquet_error(field, f"av2 rejected the value: {exc}") from exc
    except (KeyError, IndexError) as exc:
        raise parquet_error("<file>", f"av2 could not read the scenario: {exc!r}") from exc
    sid = f"av2-{scenario.scenario_id}"
    tracks, ids, category = _tracks(
        scenario, num_steps, lambda f, m: SceneError(sid, f, m, str(parquet))
    )
    if not map_json.is_file():
        raise SceneError(sid, "<map>", "map json not found", str(map_json))
    try:
        avm = ArgoverseStaticMap.from_json(map_json)
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        message = f"av2 could not read the map ({type(exc).__name__}: {exc})"
        raise SceneError(sid, "<map>", message, str(map_json)) from exc
    return tracks, ids, category, av2_lane_records(avm), sid, str(scenario.city_name)


# --- direct --------------------------------------------------------------------------


def _read_direct(parquet: Path, map_json: Path, sid: str, num_steps: int) -> tuple[Any, ...]:
    """``(tracks, ids, category, lane records, scenario id, city)`` with pyarrow and json."""
    read = read_tracks(parquet, num_steps, lambda f, m: SceneError(sid, f, m, str(parquet)))
    sid = f"av2-{read.scenario_id}"
    tracks = {
        "positions": read.positions,
        "valid": read.valid,
        "agent_type": read.agent_type,
        "focal": read.focal,
        "av": read.av,
    }
    if not map_json.is_file():
        raise SceneError(sid, "<map>", "map json not found", str(map_json))
    records = read_map_lanes(map_json, lambda f, m: SceneError(sid, f, m, str(map_json)))
    return tracks, read.track_ids, read.category, records, sid, read.city


# --- scenarios -----------------------------------------------------------------------


def load_scenario(
    parquet: str | os.PathLike[str],
    map_json: str | os.PathLike[str],
    turn_threshold_deg: float = 30.0,
    num_steps: int = NUM_STEPS,
    historical_steps: int = NUM_OBS,
    reader: str = "direct",
) -> Av2Scenario:
    """Read one Argoverse 2 scenario and its map into a validated scene.

    Args:
        parquet: ``scenario_<id>.parquet``.
        map_json: ``log_map_archive_<id>.json``.
        turn_threshold_deg: heading change that makes a lane a left / right turn.
        num_steps: steps of the scene (110 = 11 s at 10 Hz).
        historical_steps: observed steps.
        reader: ``"direct"`` (pyarrow and json) or ``"av2"`` (av2's loaders).

    Raises:
        SceneError: naming the field, the scene and the file (parquet or map json).
        ImportError: for ``reader="av2"`` when av2 is not installed.
        ValueError: for an unknown ``reader``.
    """
    if reader not in READERS:
        raise ValueError(f"reader must be one of {READERS}, got {reader!r}")
    parquet, map_json = Path(parquet), Path(map_json)
    sid = "av2-" + parquet.stem.removeprefix("scenario_")
    if not parquet.is_file():
        raise SceneError(sid, "<file>", "scenario parquet not found", str(parquet))
    read = _read_av2 if reader == "av2" else _read_direct
    tracks, ids, category, records, sid, city = read(parquet, map_json, sid, num_steps)
    lanes, map_ids = lane_arrays(
        records, turn_threshold_deg, lambda f, m: SceneError(sid, f, m, str(map_json))
    )
    scene = Scene(
        scene_id=sid,
        scored=np.isin(category, SCORED_CATEGORIES),
        historical_steps=historical_steps,
        dt=0.1,
        city=city,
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
        reader: ``"direct"`` (pyarrow and json, the default) or ``"av2"`` (av2's
            loaders; both give equal scenes, so the cache key does not depend on it).
    """

    validates_scenes = True  # scenes come back validated (see SceneSource)

    def __init__(
        self, root: str | os.PathLike[str], turn_threshold_deg: float = 30.0, reader: str = "direct"
    ) -> None:
        if reader not in READERS:
            raise ValueError(f"reader must be one of {READERS}, got {reader!r}")
        if reader == "av2":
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
        self.reader = reader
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
        return load_scenario(
            parquet, self.map_path(parquet), self.turn_threshold_deg, reader=self.reader
        )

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
