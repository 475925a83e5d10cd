"""Raw Argoverse 1 forecasting CSVs with the Argoverse 1 HD map (``av1:DIR``).

``DIR`` holds the sequences, ``DIR/data/<seq_id>.csv`` (the layout of the extracted
forecasting archives) or ``DIR/<seq_id>.csv``, and the map is the ``map_files/`` folder
of the Argoverse 1 HD maps, found in ``DIR`` or the nearest of its parents (or given as
``map_dir=``); see :mod:`fokd_pyg.data.argoverse1_map` for its files.

What a scene holds:

* agents: exactly what :func:`fokd_pyg.data.argoverse1_csv.parse_argoverse1_csv` reads
  (focal ``AGENT`` first, ``AV`` second, city-frame float64 positions, 50 steps, 20
  observed); ``scene_id`` is ``f"av1-{DIR name}-{seq_id}"``.
* lanes: the map lanes whose centreline bounding box overlaps the ``2 * half_size``
  (200 m) axis-aligned square centred on the focal agent's position at the current
  step, kept whole (:meth:`VectorMap.lanes_in_box`, the Argoverse 1 mini rule), in map
  order. Each lane's centreline vertices give its segments (``lane_start``,
  ``lane_vector``, float64, city frame, not resampled); ``lane_id`` numbers the scene's
  lanes ``0..L-1``; ``turn_direction``, ``is_intersection`` and ``traffic_control``
  come from the lane's tags.
* ``lane_edges`` (segment indices, sorted, no duplicates; relations to lanes outside
  the square are dropped):

  - ``successor``: each segment to the next segment of its lane, and the last segment
    of lane ``a`` to the first segment of lane ``b`` whenever the map lists ``b`` as a
    successor of ``a`` or ``a`` as a predecessor of ``b``; ``predecessor`` is the reverse.
  - ``left`` / ``right``: every segment of a lane to the segment of its
    ``l_neighbor_id`` / ``r_neighbor_id`` lane whose midpoint is nearest to its own
    midpoint (the rule of :mod:`fokd_pyg.data.argoverse2_lanes`). Both maps record an
    oncoming lane as a left neighbour, so ``left`` can join lanes of opposite directions.

A scene whose city has no vector map in ``map_dir`` raises a
:class:`~fokd_pyg.scene.SceneError` (field ``city``) naming the city and the expected
map file; malformed CSVs raise the errors of :mod:`fokd_pyg.data.argoverse1_csv`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.data.argoverse1_csv import Argoverse1CSV, parse_argoverse1_csv
from fokd_pyg.data.argoverse1_map import (
    CITY_IDS,
    MapNotFoundError,
    VectorMap,
    lane_table_file,
    load_vector_map,
    vector_map_file,
)
from fokd_pyg.data.lane_topology import lane_pair_edges
from fokd_pyg.files import files_fingerprint
from fokd_pyg.scene import Scene

__all__ = ["Argoverse1", "Av1Sequence", "find_map_dir", "scene_lanes"]

#: Version of how scenes are built from the files (part of ``cache_key``).
SCENE_VERSION = 1


def find_map_dir(start: str | os.PathLike[str]) -> Path:
    """The ``map_files/`` folder in ``start`` or the nearest of its parents.

    Raises:
        FileNotFoundError: naming the folders searched.
    """
    start = Path(start).resolve()
    base = start if start.is_dir() else start.parent
    searched = [base, *base.parents]
    for folder in searched:
        if (folder / "map_files").is_dir():
            return folder / "map_files"
    raise FileNotFoundError(
        f"no map_files/ folder (the Argoverse 1 HD maps) in {base} or its parents; "
        "give its path as map_dir="
    )


def scene_lanes(vm: VectorMap, lanes: np.ndarray) -> dict[str, Any]:
    """Scene lane fields for the map lanes ``lanes`` (lane numbers, in scene order).

    Returns:
        ``lane_start``, ``lane_vector``, ``lane_id``, ``is_intersection``,
        ``turn_direction``, ``traffic_control`` and ``lane_edges`` (module docstring).
    """
    lanes = np.asarray(lanes, np.int64)
    lines = [vm.centerline(int(k)) for k in lanes]
    sizes = np.array([len(line) - 1 for line in lines], np.int64)
    local = np.full(vm.num_lanes, -1, np.int64)
    local[lanes] = np.arange(lanes.size)
    lane_id = np.repeat(np.arange(lanes.size), sizes)
    if lines:
        start = np.concatenate([line[:-1] for line in lines])
        vector = np.concatenate([np.diff(line, axis=0) for line in lines])
    else:
        start = vector = np.zeros((0, 2), np.float64)

    pairs: list[tuple[int, int]] = []
    for a, k in enumerate(lanes):
        pairs += [(a, int(local[b])) for b in vm.successors_of(int(k)) if local[b] >= 0]
        pairs += [(int(local[p]), a) for p in vm.predecessors_of(int(k)) if local[p] >= 0]
    succ = np.array(pairs, np.int64).reshape(-1, 2).T
    sides = {}
    for name, target in (("left", vm.left), ("right", vm.right)):
        other = local[target[lanes]]
        other[target[lanes] < 0] = -1
        has = np.flatnonzero(other >= 0)
        sides[name] = np.stack([has, other[has]]).astype(np.int64)
    edges = lane_pair_edges(start, vector, lane_id, succ, sides["left"], sides["right"])
    return {
        "lane_start": start,
        "lane_vector": vector,
        "lane_id": lane_id,
        "is_intersection": np.repeat(vm.is_intersection[lanes], sizes),
        "turn_direction": np.repeat(vm.turn_direction[lanes], sizes).astype(np.int64),
        "traffic_control": np.repeat(vm.traffic_control[lanes], sizes),
        "lane_edges": edges,
    }


@dataclass
class Av1Sequence:
    """A loaded sequence: the scene and the map lane id of each of its lanes.

    Attributes:
        scene: The validated scene.
        map_lane_ids: ``[L lanes]`` int64 map lane id of each ``lane_id``.
    """

    scene: Scene
    map_lane_ids: np.ndarray


class Argoverse1:
    """Raw Argoverse 1 sequences with lanes from the HD map (see the module docstring).

    Args:
        root: folder holding ``data/*.csv`` or ``*.csv``.
        map_dir: the ``map_files/`` folder; default: found in ``root`` or its parents.
        half_size: half the side of the square that selects a scene's lanes [m].
        cache_dir: optional folder for the parsed maps (see
            :func:`~fokd_pyg.data.argoverse1_map.load_vector_map`).
        tolerance: accepted deviation of the step length from 0.1 s [s].

    Maps are parsed on first use, once per process and city; they are not pickled with
    the source.
    """

    validates_scenes = True  # scenes come back validated (see SceneSource)

    def __init__(
        self,
        root: str | os.PathLike[str],
        map_dir: str | os.PathLike[str] | None = None,
        half_size: float = 100.0,
        cache_dir: str | os.PathLike[str] | None = None,
        tolerance: float = 0.02,
    ) -> None:
        root_path = Path(root)
        if not root_path.is_dir():
            raise FileNotFoundError(f"Argoverse 1 folder not found: {root_path}")
        csv_dir = root_path / "data" if (root_path / "data").is_dir() else root_path
        self.csv = Argoverse1CSV(csv_dir, tolerance=tolerance)
        self.root = root_path.resolve()
        self.files = self.csv.files
        self.map_dir = Path(map_dir).resolve() if map_dir is not None else find_map_dir(root_path)
        if not self.map_dir.is_dir():
            raise FileNotFoundError(f"Argoverse 1 map folder not found: {self.map_dir}")
        self.half_size = float(half_size)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.tolerance = tolerance
        self.split = self.root.name
        self.name = f"av1-{self.split}"

    def __len__(self) -> int:
        return len(self.files)

    def _map(self, scene: Scene) -> VectorMap:
        try:
            return load_vector_map(self.map_dir, scene.city, self.cache_dir)
        except MapNotFoundError as exc:
            raise scene.error("city", str(exc)) from exc

    def load(self, index: int) -> Av1Sequence:
        """Sequence ``index`` with the map ids of its lanes."""
        path = self.files[index]
        scene = parse_argoverse1_csv(
            path, scene_id=f"av1-{self.split}-{path.stem}", tolerance=self.tolerance
        )
        vm = self._map(scene)
        origin = scene.positions[scene.focal, scene.historical_steps - 1]
        lanes = vm.lanes_in_box(origin, self.half_size)
        for name, value in scene_lanes(vm, lanes).items():
            setattr(scene, name, value)
        return Av1Sequence(scene.validate(), vm.lane_ids[lanes].copy())

    def __getitem__(self, index: int) -> Scene:
        return self.load(index).scene

    def map_files(self) -> list[Path]:
        """The map files scenes are built from (present or not): XML and lane table per city."""
        return [
            f
            for city in CITY_IDS
            for f in (vector_map_file(self.map_dir, city), lane_table_file(self.map_dir, city))
        ]

    def cache_key(self) -> dict[str, Any]:
        return {
            "kind": "av1",
            "version": SCENE_VERSION,
            "path": str(self.root),
            "files": len(self.files),
            "fingerprint": files_fingerprint(self.files, self.root),
            "map_dir": str(self.map_dir),
            "map_fingerprint": files_fingerprint(self.map_files(), self.map_dir),
            "half_size": self.half_size,
            "tolerance": self.tolerance,
        }

    def __repr__(self) -> str:
        return f"Argoverse1({str(self.root)!r}, map_dir={str(self.map_dir)!r})"
