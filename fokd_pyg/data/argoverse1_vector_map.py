"""One city's Argoverse 1 lanes as arrays (:class:`VectorMap`), the map's file names and
its errors.

:mod:`fokd_pyg.data.argoverse1_map_xml` parses the XML into a :class:`VectorMap`;
:func:`fokd_pyg.data.argoverse1_map.load_vector_map` caches it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CITY_IDS",
    "MapError",
    "MapNotFoundError",
    "MapWarning",
    "VectorMap",
    "lane_table_file",
    "vector_map_file",
]

#: Argoverse 1 city name -> the city id in its map file names.
CITY_IDS: dict[str, int] = {"PIT": 10314, "MIA": 10316}


class MapError(ValueError):
    """A vector map file that cannot be read (not well-formed XML, ...)."""


class MapNotFoundError(FileNotFoundError):
    """The vector map of a city is not where it is expected."""


class MapWarning(UserWarning):
    """Lanes or relations of a vector map were skipped (the message names them)."""


def vector_map_file(map_dir: str | os.PathLike[str], city: str) -> Path:
    """``map_dir / pruned_argoverse_{city}_{id}_vector_map.xml``.

    Raises:
        MapNotFoundError: for a city other than ``PIT`` / ``MIA``.
    """
    if city not in CITY_IDS:
        raise MapNotFoundError(
            f"no Argoverse 1 map for city {city!r}: the cities are {', '.join(CITY_IDS)}"
        )
    return Path(map_dir) / f"pruned_argoverse_{city}_{CITY_IDS[city]}_vector_map.xml"


def lane_table_file(map_dir: str | os.PathLike[str], city: str) -> Path:
    """``map_dir / {city}_{id}_tableidx_to_laneid_map.json`` (the lane order; optional)."""
    return Path(map_dir) / f"{city}_{CITY_IDS[city]}_tableidx_to_laneid_map.json"


@dataclass
class VectorMap:
    """One city's lanes (``K`` lanes, numbered ``0..K-1``; see the module docstring).

    Relations are lane numbers, not map ids; ``-1`` means no neighbour.

    Attributes:
        city: ``PIT`` or ``MIA`` (or ``""`` when unknown).
        path: The XML file.
        lane_ids: ``[K]`` int64 map lane id of each lane.
        points: ``[P, 2]`` float64 centreline vertices of all lanes, lane after lane.
        point_ptr: ``[K + 1]`` int64: lane ``k`` owns ``points[point_ptr[k]:point_ptr[k + 1]]``.
        turn_direction: ``[K]`` int64 :class:`~fokd_pyg.scene.TurnDirection` codes.
        is_intersection, traffic_control: ``[K]`` bool.
        left, right: ``[K]`` int64 neighbour lane (``-1``: none).
        successor_ptr, successors: CSR lists: lane ``k``'s successors are
            ``successors[successor_ptr[k]:successor_ptr[k + 1]]``, in file order.
        predecessor_ptr, predecessors: the same for predecessors.
    """

    city: str
    path: Path
    lane_ids: np.ndarray
    points: np.ndarray
    point_ptr: np.ndarray
    turn_direction: np.ndarray
    is_intersection: np.ndarray
    traffic_control: np.ndarray
    left: np.ndarray
    right: np.ndarray
    successor_ptr: np.ndarray
    successors: np.ndarray
    predecessor_ptr: np.ndarray
    predecessors: np.ndarray
    _bounds: np.ndarray | None = field(default=None, repr=False)
    _tree: Any = field(default=None, repr=False)
    _index: dict[int, int] | None = field(default=None, repr=False)

    _ARRAYS = (
        "lane_ids",
        "points",
        "point_ptr",
        "turn_direction",
        "is_intersection",
        "traffic_control",
        "left",
        "right",
        "successor_ptr",
        "successors",
        "predecessor_ptr",
        "predecessors",
    )

    @property
    def num_lanes(self) -> int:
        return int(self.lane_ids.shape[0])

    def index(self, lane_id: int) -> int:
        """The lane number of map lane id ``lane_id`` (KeyError if absent)."""
        if self._index is None:
            self._index = {int(m): k for k, m in enumerate(self.lane_ids)}
        return self._index[int(lane_id)]

    def centerline(self, lane: int) -> np.ndarray:
        """``[n, 2]`` float64 centreline of lane number ``lane`` (n >= 2)."""
        return self.points[self.point_ptr[lane] : self.point_ptr[lane + 1]]

    def successors_of(self, lane: int) -> np.ndarray:
        return self.successors[self.successor_ptr[lane] : self.successor_ptr[lane + 1]]

    def predecessors_of(self, lane: int) -> np.ndarray:
        return self.predecessors[self.predecessor_ptr[lane] : self.predecessor_ptr[lane + 1]]

    @property
    def bounds(self) -> np.ndarray:
        """``[K, 4]`` float64 centreline bounding boxes ``(x_min, y_min, x_max, y_max)``."""
        if self._bounds is None:
            lane = np.repeat(np.arange(self.num_lanes), np.diff(self.point_ptr))
            lo = np.full((self.num_lanes, 2), np.inf)
            hi = np.full((self.num_lanes, 2), -np.inf)
            np.minimum.at(lo, lane, self.points)
            np.maximum.at(hi, lane, self.points)
            self._bounds = np.concatenate([lo, hi], axis=1)
        return self._bounds

    def lanes_in_box(self, center: np.ndarray, half_size: float = 100.0) -> np.ndarray:
        """Lane numbers (ascending) whose centreline bounding box overlaps the closed,
        axis-aligned square of side ``2 * half_size`` centred on ``center``.

        This is the Argoverse 1 mini selection rule (its FORMAT.md): every lane whose
        centreline bounding box overlaps the 200 m x 200 m square centred on the focal
        agent's current position, kept whole; a box that only touches the square counts.
        A shapely ``STRtree`` over the boxes finds the candidates; the overlap is then
        tested exactly on the stored bounds.
        """
        import shapely

        cx, cy = (float(v) for v in np.asarray(center, np.float64)[:2])
        h = float(half_size)
        if self.num_lanes == 0:
            return np.zeros(0, np.int64)
        if self._tree is None:
            b = self.bounds
            self._tree = shapely.STRtree(shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3]))
        cand = np.asarray(self._tree.query(shapely.box(cx - h, cy - h, cx + h, cy + h)), np.int64)
        b = self.bounds[cand]
        hit = (b[:, 0] <= cx + h) & (b[:, 2] >= cx - h) & (b[:, 1] <= cy + h) & (b[:, 3] >= cy - h)
        return np.sort(cand[hit])

    def arrays(self) -> dict[str, np.ndarray]:
        """The map as plain arrays (what the ``.npz`` cache stores)."""
        out = {name: getattr(self, name) for name in self._ARRAYS}
        out["city"] = np.array(self.city)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], path: Path) -> VectorMap:
        return cls(
            city=str(arrays["city"]),
            path=path,
            **{name: np.asarray(arrays[name]) for name in cls._ARRAYS},  # type: ignore[arg-type]
        )
