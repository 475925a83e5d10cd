"""The neutral scene record every data source produces, and its one validator.

A :class:`Scene` holds plain numpy arrays in a source's own (world) frame. Graph
building (:mod:`fokd_pyg.graph`) moves it into the scene frame; nothing here knows
about torch.

Shapes use ``N`` agents, ``T = T_obs + T_fut`` steps and ``L`` lane segments.

Every observed position and lane point must lie within :data:`MAX_EXTENT_M` (10 km) of
the scene origin, the reference agent's (the AV, else the focal agent) position at the
current step (:func:`fokd_pyg.graph.scene_frame`): a scene spans a few hundred metres,
and a coordinate beyond that is a unit or parsing error (graphs hold float32 offsets
from the origin).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

__all__ = [
    "AgentType",
    "LANE_EDGE_TYPES",
    "MAX_EXTENT_M",
    "Scene",
    "SceneError",
    "TurnDirection",
]


class AgentType(IntEnum):
    """Agent categories shared by all sources (``Scene.agent_type``)."""

    VEHICLE = 0
    PEDESTRIAN = 1
    CYCLIST = 2
    BUS = 3
    STATIC = 4
    UNKNOWN = 5


class TurnDirection(IntEnum):
    """Lane turn direction (``Scene.turn_direction``), Argoverse convention."""

    NONE = 0
    LEFT = 1
    RIGHT = 2


#: Largest distance (m) of an observed position or a lane point from the scene origin.
MAX_EXTENT_M = 10_000.0

#: Names of the optional lane-graph relations in ``Scene.lane_edges``.
LANE_EDGE_TYPES: tuple[str, ...] = ("successor", "predecessor", "left", "right")


class SceneError(ValueError):
    """A scene failed validation; the message names the scene, the field and the file."""

    def __init__(
        self, scene_id: str, field_name: str, message: str, source: str | None = None
    ) -> None:
        where = f" (file {source})" if source else ""
        super().__init__(f"scene {scene_id!r}{where}: field {field_name!r}: {message}")
        self.scene_id = scene_id
        self.field = field_name
        self.message = message
        self.source = source

    def __reduce__(self) -> tuple[type, tuple[str, str, str, str | None]]:
        # picklable, so that errors raised in worker processes arrive intact
        return (SceneError, (self.scene_id, self.field, self.message, self.source))


def _empty_edges() -> dict[str, np.ndarray]:
    return {}


@dataclass
class Scene:
    """One traffic scene: agent tracks and (optionally) the lane map around them.

    Attributes:
        scene_id: Unique name of the scene within its source.
        positions: ``[N, T, 2]`` float agent positions in metres (world frame);
            values where ``valid`` is False are ignored.
        valid: ``[N, T]`` bool, True where a position was observed.
        agent_type: ``[N]`` int64 :class:`AgentType` codes.
        focal: Index of the scored (focal) agent; must be observed at ``historical_steps - 1``.
        historical_steps: Number of observed steps ``T_obs``; steps
            ``historical_steps..T-1`` are future (``future_steps`` of them).
        av: Index of the autonomous vehicle, or None when the source has none.
        scored: ``[N]`` bool, the agents a benchmark scores (Argoverse 2's scored and focal
            tracks); None: the focal agent alone.
        lane_start: ``[L, 2]`` float start point of every lane centreline segment.
        lane_vector: ``[L, 2]`` float segment vector (end minus start), never zero.
        lane_id: ``[L]`` int64 id of the lane a segment belongs to (segments of a
            lane are contiguous and ordered along it).
        is_intersection: ``[L]`` bool, segment lies in an intersection.
        turn_direction: ``[L]`` int64 :class:`TurnDirection` codes.
        traffic_control: ``[L]`` bool, lane has traffic control.
        lane_edges: Optional lane-graph relations over segments: name in
            :data:`LANE_EDGE_TYPES` -> ``[2, E]`` int64 (source segment, target segment).
        dt: Seconds between steps.
        city: Optional city / town name.
        source: File the scene was read from (named in validation errors).
    """

    scene_id: str
    positions: np.ndarray
    valid: np.ndarray
    agent_type: np.ndarray
    focal: int
    historical_steps: int
    av: int | None = None
    scored: np.ndarray | None = None
    lane_start: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    lane_vector: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    lane_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    is_intersection: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    turn_direction: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    traffic_control: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    lane_edges: dict[str, np.ndarray] = field(default_factory=_empty_edges)
    dt: float = 0.1
    city: str = ""
    source: str | None = None

    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.positions.shape[1])

    @property
    def future_steps(self) -> int:
        return self.num_steps - self.historical_steps

    @property
    def num_lanes(self) -> int:
        return int(self.lane_start.shape[0])

    @property
    def has_map(self) -> bool:
        return self.num_lanes > 0

    def error(self, field_name: str, message: str) -> SceneError:
        """A :class:`SceneError` about ``field_name`` of this scene."""
        return SceneError(str(self.scene_id), field_name, message, self.source)

    def validate(self) -> Scene:
        """Check shapes, dtypes, finiteness, indices, step counts and the extent
        (:data:`MAX_EXTENT_M` from the scene origin).

        Returns:
            ``self``, so that ``Scene(...).validate()`` chains.

        Raises:
            SceneError: naming the first offending field, the scene and its file.
        """
        self._validate_agents()
        self._validate_lanes()
        self._validate_extent()
        return self

    def _validate_extent(self) -> None:
        ref = self.av if self.av is not None else self.focal
        cur = self.historical_steps - 1
        origin = self.positions[ref, cur].astype(np.float64)
        where = (
            f"from the scene origin (agent {ref} at step {cur}); the bound is {MAX_EXTENT_M:g} m"
        )
        dist = _distance(self.positions, origin)
        far = self.valid & (dist > MAX_EXTENT_M)
        if far.any():
            a, t = np.argwhere(far)[0]
            lies = _metres(dist[a, t])
            raise self.error("positions", f"agent {a} at step {t} lies {lies} m {where}")
        start = self.lane_start.astype(np.float64)
        with np.errstate(over="ignore"):  # a sum beyond float64 is inf, still refused
            end = start + self.lane_vector
        for name, points in (("lane_start", start), ("lane_vector", end)):
            if not points.size:
                continue
            dist = _distance(points, origin)
            if (dist > MAX_EXTENT_M).any():
                row = int(np.argmax(dist > MAX_EXTENT_M))
                what = "starts" if name == "lane_start" else "ends"
                raise self.error(name, f"segment {row} {what} {_metres(dist[row])} m {where}")

    def _validate_agents(self) -> None:
        pos, valid = self.positions, self.valid
        if not isinstance(pos, np.ndarray) or pos.ndim != 3 or pos.shape[2] != 2:
            raise self.error("positions", f"expected [N, T, 2], got {_shape(pos)}")
        if not np.issubdtype(pos.dtype, np.floating):
            raise self.error("positions", f"expected a float dtype, got {pos.dtype}")
        n, t = pos.shape[:2]
        if n == 0:
            raise self.error("positions", "empty scene: no agents")
        if not isinstance(valid, np.ndarray) or valid.shape != (n, t):
            raise self.error("valid", f"expected [{n}, {t}], got {_shape(valid)}")
        if valid.dtype != np.bool_:
            raise self.error("valid", f"expected bool, got {valid.dtype}")
        if (
            not isinstance(self.historical_steps, (int, np.integer))
            or not 1 <= self.historical_steps < t
        ):
            raise self.error(
                "historical_steps",
                f"must be in [1, {t - 1}] for {t} steps, got {self.historical_steps}",
            )
        bad = valid & ~np.isfinite(pos).all(axis=-1)
        if bad.any():
            a, s = np.argwhere(bad)[0]
            raise self.error(
                "positions", f"non-finite value at agent {a}, step {s} ({bad.sum()} in all)"
            )
        types = self.agent_type
        if not isinstance(types, np.ndarray) or types.shape != (n,):
            raise self.error("agent_type", f"expected [{n}], got {_shape(types)}")
        if not np.issubdtype(types.dtype, np.integer):
            raise self.error("agent_type", f"expected an integer dtype, got {types.dtype}")
        if n and (types.min() < 0 or types.max() >= len(AgentType)):
            raise self.error("agent_type", f"codes must be in [0, {len(AgentType) - 1}]")
        self._validate_agent_index("focal", self.focal, required=True)
        self._validate_agent_index("av", self.av, required=False)
        if self.scored is not None:
            if not isinstance(self.scored, np.ndarray) or self.scored.shape != (n,):
                raise self.error("scored", f"expected [{n}], got {_shape(self.scored)}")
            if self.scored.dtype != bool:
                raise self.error("scored", f"expected bool, got {self.scored.dtype}")
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise self.error("dt", f"must be positive, got {self.dt}")

    def _validate_agent_index(self, name: str, index: int | None, required: bool) -> None:
        if index is None:
            if required:
                raise self.error(name, "is required")
            return
        if not isinstance(index, (int, np.integer)) or not 0 <= index < self.num_agents:
            raise self.error(name, f"index {index} out of range for {self.num_agents} agents")
        if not self.valid[index, self.historical_steps - 1]:
            raise self.error(
                name,
                f"agent {index} is not observed at the current step {self.historical_steps - 1}",
            )

    def _validate_lanes(self) -> None:
        start = self.lane_start
        if not isinstance(start, np.ndarray) or start.ndim != 2 or start.shape[1] != 2:
            raise self.error("lane_start", f"expected [L, 2], got {_shape(start)}")
        num_lanes = start.shape[0]
        if self.lane_vector.shape != (num_lanes, 2):
            raise self.error(
                "lane_vector", f"expected [{num_lanes}, 2], got {_shape(self.lane_vector)}"
            )
        for name in ("lane_start", "lane_vector"):
            arr = getattr(self, name)
            if not np.issubdtype(arr.dtype, np.floating):
                raise self.error(name, f"expected a float dtype, got {arr.dtype}")
            if not np.isfinite(arr).all():
                row = int(np.argwhere(~np.isfinite(arr).all(axis=1))[0, 0])
                raise self.error(name, f"non-finite value at segment {row}")
        zero = (self.lane_vector == 0).all(axis=1)
        if zero.any():
            raise self.error("lane_vector", f"zero-length segment at index {int(np.argmax(zero))}")
        for name, kind in (
            ("lane_id", "int"),
            ("is_intersection", "bool"),
            ("turn_direction", "int"),
            ("traffic_control", "bool"),
        ):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.shape != (num_lanes,):
                raise self.error(name, f"expected [{num_lanes}], got {_shape(arr)}")
            ok = arr.dtype == np.bool_ if kind == "bool" else np.issubdtype(arr.dtype, np.integer)
            if not ok:
                raise self.error(name, f"expected {kind} dtype, got {arr.dtype}")
        if num_lanes and not np.isin(self.turn_direction, list(TurnDirection)).all():
            raise self.error("turn_direction", "codes must be 0 (none), 1 (left) or 2 (right)")
        for name, edges in self.lane_edges.items():
            if name not in LANE_EDGE_TYPES:
                raise self.error("lane_edges", f"unknown relation {name!r}")
            if not isinstance(edges, np.ndarray) or edges.ndim != 2 or edges.shape[0] != 2:
                raise self.error(f"lane_edges[{name}]", f"expected [2, E], got {_shape(edges)}")
            if not np.issubdtype(edges.dtype, np.integer):
                raise self.error(f"lane_edges[{name}]", f"expected int dtype, got {edges.dtype}")
            if edges.size and (edges.min() < 0 or edges.max() >= num_lanes):
                raise self.error(
                    f"lane_edges[{name}]", f"segment index out of range for {num_lanes} segments"
                )


def _distance(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Euclidean distance [m] of ``points`` ``[..., 2]`` from ``origin`` in float64,
    without squaring (``np.hypot``): a coordinate of 1e300 gives 1e300, not an overflow
    to inf; only a distance beyond float64's range is inf."""
    with np.errstate(over="ignore"):
        diff = points.astype(np.float64) - origin
        return np.hypot(diff[..., 0], diff[..., 1])


def _metres(distance: float) -> str:
    """A distance for a message: whole metres up to a million, then 3 significant
    digits (``1e+300``)."""
    if not np.isfinite(distance):
        return f"more than {np.finfo(np.float64).max:.3g}"
    return f"{distance:.0f}" if distance < 1e6 else f"{distance:.3g}"


def _shape(value: object) -> str:
    shape = getattr(value, "shape", None)
    return f"shape {list(shape)}" if shape is not None else type(value).__name__
