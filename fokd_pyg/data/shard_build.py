"""The graphs of a whole shard built at once, straight into the shard codec's form.

:func:`build_encoded_shard` returns exactly ``encode_shard([build_graph(s, ...) for s in
scenes])`` (:mod:`fokd_pyg.graph`, :mod:`fokd_pyg.data.shard_codec`): the same fields in
the same order, the same dtypes and the same values, bit for bit. It computes them over
the scenes' arrays concatenated (``[sum N, T, 2]`` agents, ``[sum L, 2]`` lanes) instead
of scene by scene, and builds no ``HeteroData``: graph building and encoding are a few
hundred small numpy and PyG calls per scene, whose per-call cost, not arithmetic, is most
of a scene's build time. What stays per scene is cheap: the scene frame (the same
:func:`~fokd_pyg.graph.scene_frame` call, so the same floats), the radius edges (one
``[nodes, agents]`` distance test per scene, as :func:`~fokd_pyg.graph.build_graph`) and
the lane relations' offsets.

Scenes of different step counts cannot share the concatenated arrays; for them (and for
no scenes) it falls back to building graph by graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from fokd_pyg.data.shard_codec import (
    SCHEMA_VERSION,
    SHARD_FORMAT,
    encode_shard,
    pack_field,
    pack_values,
)
from fokd_pyg.graph import _radius_edges, agent_arrays, build_graph, scene_frame
from fokd_pyg.lane_dilations import dilated_relations, dilated_successor_types
from fokd_pyg.scene import LANE_EDGE_TYPES, Scene

__all__ = ["build_encoded_shard"]

StoreKey = str | tuple[str, str, str] | None


class _Fields:
    """The shard's fields in the order ``encode_shard`` writes them: the global and node
    stores' attributes first, then the edge stores', each in the order set."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.nodes: list[dict[str, Any]] = []
        self.edges: list[dict[str, Any]] = []

    def _add(self, entry: dict[str, Any]) -> None:
        (self.edges if isinstance(entry["store"], tuple) else self.nodes).append(entry)

    def items(self, store: StoreKey, attr: str, values: list[Any]) -> None:
        self._add({"store": store, "attr": attr, **pack_values(values)})

    def tensor(self, store: StoreKey, attr: str, data: np.ndarray, sizes: np.ndarray) -> None:
        """``data`` concatenated along its first axis (the last for ``edge_index``)."""
        dim = 1 if attr == "edge_index" else 0
        packed = pack_field(
            torch.from_numpy(np.ascontiguousarray(data)),
            dim,
            sizes.tolist(),
            [True] * self.count,
        )
        self._add({"store": store, "attr": attr, **packed})

    def shard(self) -> dict[str, Any]:
        return {
            "format": SHARD_FORMAT,
            "schema": SCHEMA_VERSION,
            "count": self.count,
            "fields": self.nodes + self.edges,
        }


def _offsets(sizes: np.ndarray) -> np.ndarray:
    """``[S + 1]`` start of every scene's rows, then the total."""
    out = np.zeros(sizes.size + 1, np.int64)
    np.cumsum(sizes, out=out[1:])
    return out


def build_encoded_shard(
    scenes: list[Scene],
    radius: float = 50.0,
    proxy_stride: int = 1,
    with_lanes: bool = True,
    with_proxies: bool = True,
    prune_lanes: bool = True,
    validate: bool = True,
    lane_dilations: int = 0,
) -> dict[str, Any]:
    """``encode_shard([build_graph(scene, ...) for scene in scenes])``, built at once.

    Args:
        scenes: The shard's scenes (world frame).
        radius, proxy_stride, with_lanes, with_proxies, prune_lanes, validate,
            lane_dilations: As :func:`~fokd_pyg.graph.build_graph`.

    Returns:
        The shard dict of :func:`~fokd_pyg.data.shard_codec.encode_shard`.
    """
    kwargs: dict[str, Any] = dict(
        radius=radius,
        proxy_stride=proxy_stride,
        with_lanes=with_lanes,
        with_proxies=with_proxies,
        prune_lanes=prune_lanes,
        lane_dilations=lane_dilations,
    )
    steps = {(s.historical_steps, s.positions.shape[1]) for s in scenes}
    if len(steps) != 1:  # none, or scenes of different lengths: graph by graph
        return encode_shard([build_graph(s, validate=validate, **kwargs) for s in scenes])
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    if proxy_stride < 1:
        raise ValueError(f"proxy_stride must be >= 1, got {proxy_stride}")
    if validate:
        for scene in scenes:
            scene.validate()
    ((t_obs, _),) = steps
    fields = _Fields(len(scenes))
    agents = _agents(fields, scenes, t_obs)
    if with_lanes:
        _lanes(fields, scenes, agents, radius, prune_lanes, lane_dilations)
    if with_proxies:
        _proxies(fields, agents, t_obs, proxy_stride, radius)
    return fields.shard()


@dataclass
class _Agents:
    """The kept agents of every scene, concatenated (what lanes and proxies read)."""

    pos: np.ndarray  # [K, T, 2] float32 scene frame, zero where unobserved
    valid: np.ndarray  # [K, T] bool
    type: np.ndarray  # [K] int64
    offsets: np.ndarray  # [S + 1] first kept agent of every scene, then K
    origin: np.ndarray  # [S, 2] float64 scene origins
    cos: np.ndarray  # [S] float64 of the scene angles
    sin: np.ndarray  # [S]


def _agents(fields: _Fields, scenes: list[Scene], t_obs: int) -> _Agents:
    count = len(scenes)
    frames = [scene_frame(s) for s in scenes]
    origin = np.stack([o for o, _ in frames])  # [S, 2] float64
    theta = [t for _, t in frames]
    cos = np.array([float(np.cos(t)) for t in theta])
    sin = np.array([float(np.sin(t)) for t in theta])
    fields.items(None, "scene_id", [str(s.scene_id) for s in scenes])
    fields.tensor(None, "origin", origin.astype(np.float32), np.ones(count, np.int64))
    fields.tensor(None, "theta", np.array(theta, np.float32), np.ones(count, np.int64))

    sizes = np.array([s.positions.shape[0] for s in scenes], np.int64)
    positions = np.concatenate([s.positions for s in scenes]).astype(np.float64, copy=False)
    valid_all = np.concatenate([s.valid for s in scenes])
    keep = valid_all[:, :t_obs].any(axis=1)
    scene_of = np.repeat(np.arange(count), sizes)[keep]
    kept_sizes = np.bincount(scene_of, minlength=count).astype(np.int64)
    offsets = _offsets(kept_sizes)
    valid = valid_all[keep]
    # The scene-frame transform of build_graph's _to_frame, per row with its scene's frame.
    p = positions[keep] - origin[scene_of, None]
    c, s_ = cos[scene_of, None], sin[scene_of, None]
    pos = np.empty(p.shape, np.float32)
    pos[..., 0] = p[..., 0] * c + p[..., 1] * s_
    pos[..., 1] = -p[..., 0] * s_ + p[..., 1] * c
    pos[~valid] = 0.0

    n = pos.shape[0]
    padding, x, bos, heading, y = agent_arrays(pos, valid, t_obs)

    # A row's index among its scene's kept agents; the focal and AV rows are kept (the
    # scene requires them observed at the current step).
    first_row = _offsets(sizes)[:-1]
    local = np.cumsum(keep) - 1  # kept index of every original row
    focal = np.array([local[first_row[i] + s.focal] for i, s in enumerate(scenes)], np.int64)
    is_focal = np.zeros(n, bool)
    is_focal[focal] = True
    is_av = np.zeros(n, bool)
    is_av[[local[first_row[i] + s.av] for i, s in enumerate(scenes) if s.av is not None]] = True
    scored = np.concatenate(
        [s.scored if s.scored is not None else np.zeros(len(s.positions), bool) for s in scenes]
    )[keep]
    agent_type = np.concatenate([s.agent_type for s in scenes]).astype(np.int64)[keep]
    track = (np.flatnonzero(keep) - first_row[scene_of]).astype(np.int64)

    fields.items("agent", "num_nodes", [int(k) for k in kept_sizes])
    for attr, value in (
        ("x", x),
        ("pos", pos[:, :t_obs]),
        ("padding_mask", padding),
        ("bos_mask", bos),
        ("heading", heading),
        ("type", agent_type),
        ("y", y),
        ("is_focal", is_focal),
        ("is_av", is_av),
        ("is_scored", scored | is_focal),
    ):
        fields.tensor("agent", attr, value, kept_sizes)
    fields.tensor("agent", "focal_index", focal - offsets[:-1], np.ones(count, np.int64))
    fields.tensor("agent", "track_index", track, kept_sizes)
    return _Agents(
        pos=pos, valid=valid, type=agent_type, offsets=offsets, origin=origin, cos=cos, sin=sin
    )


def _rotated(points: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """``[M, 2]`` float64 points rotated by ``-theta`` of their rows: float32."""
    out = np.empty(points.shape, np.float32)
    out[:, 0] = points[:, 0] * cos + points[:, 1] * sin
    out[:, 1] = -points[:, 0] * sin + points[:, 1] * cos
    return out


def _current(agents: _Agents, i: int, cur: int) -> tuple[np.ndarray, np.ndarray]:
    """Scene ``i``'s kept agents' current positions ``[N_i, 2]`` and observed flags."""
    a0, a1 = agents.offsets[i], agents.offsets[i + 1]
    return agents.pos[a0:a1, cur], agents.valid[a0:a1, cur]


def _lanes(
    fields: _Fields,
    scenes: list[Scene],
    agents: _Agents,
    radius: float,
    prune: bool,
    dilations: int,
) -> None:
    count = len(scenes)
    cur = scenes[0].historical_steps - 1
    sizes = np.array([s.lane_start.shape[0] for s in scenes], np.int64)
    offsets = _offsets(sizes)
    scene_of = np.repeat(np.arange(count), sizes)
    starts = np.concatenate([s.lane_start for s in scenes]).astype(np.float64, copy=False)
    vectors = np.concatenate([s.lane_vector for s in scenes]).astype(np.float64, copy=False)
    cos, sin = agents.cos[scene_of], agents.sin[scene_of]
    start = _rotated(starts - agents.origin[scene_of], cos, sin)
    vec = _rotated(vectors - 0.0, cos, sin)  # build_graph subtracts a zero origin too

    edges = []
    kept = np.zeros(start.shape[0], bool) if prune else np.ones(start.shape[0], bool)
    for i in range(count):
        agent_cur, agent_ok = _current(agents, i, cur)
        e = _radius_edges(start[offsets[i] : offsets[i + 1]], agent_cur, agent_ok, radius)
        edges.append(e)
        if prune:
            kept[offsets[i] + e[0]] = True
    kept_sizes = np.bincount(scene_of[kept], minlength=count).astype(np.int64)
    # remap: a lane's index among its scene's kept lanes (-1 where dropped)
    remap = np.where(kept, np.cumsum(kept) - 1 - _offsets(kept_sizes)[scene_of], -1)
    if prune:
        edges = [np.stack([remap[offsets[i] + e[0]], e[1]]) for i, e in enumerate(edges)]

    fields.items("lane", "num_nodes", [int(k) for k in kept_sizes])
    fields.tensor("lane", "position", start[kept], kept_sizes)
    fields.tensor("lane", "vector", vec[kept], kept_sizes)
    for attr in ("is_intersection", "turn_direction", "traffic_control", "lane_id"):
        values = np.concatenate([getattr(s, attr) for s in scenes]).astype(np.int64)
        fields.tensor("lane", attr, values[kept], kept_sizes)
    _edge_field(fields, ("lane", "to", "agent"), edges)
    for rel in LANE_EDGE_TYPES:
        rel_edges = []
        for i, s in enumerate(scenes):
            given = s.lane_edges.get(rel)
            if given is None or given.size == 0:
                rel_edges.append(np.zeros((2, 0), np.int64))
                continue
            mapped = remap[offsets[i] + given]
            rel_edges.append(mapped[:, (mapped >= 0).all(axis=0)])
        _edge_field(fields, ("lane", rel, "lane"), rel_edges)
        if rel == "successor":
            successors = rel_edges
    if dilations > 1:  # per scene, as build_graph: each scene's powers of its own S
        powers = [
            dilated_relations(torch.from_numpy(np.ascontiguousarray(e)), int(n), dilations)[1:]
            for e, n in zip(successors, kept_sizes, strict=True)
        ]
        for k, key in enumerate(dilated_successor_types(dilations)):
            _edge_field(fields, key, [p[k].numpy() for p in powers])


def _edge_field(fields: _Fields, store: tuple[str, str, str], edges: list[np.ndarray]) -> None:
    sizes = np.array([e.shape[1] for e in edges], np.int64)
    fields.tensor(store, "edge_index", np.concatenate(edges, axis=1).astype(np.int64), sizes)


def _proxies(fields: _Fields, agents: _Agents, t_obs: int, stride: int, radius: float) -> None:
    count = agents.offsets.size - 1
    cur = t_obs - 1
    hist = agents.valid[:, :t_obs]
    both = hist[:, 1:] & hist[:, :-1]  # displacement ending at step t = k + 1
    steps = np.arange(1, t_obs)
    both &= ((t_obs - 1 - steps) % stride == 0)[None, :]
    agent_idx, k = np.nonzero(both)  # kept-agent rows in scene order, then steps
    start = agents.pos[agent_idx, k]
    vec = agents.pos[agent_idx, k + 1] - start
    scene_of = np.searchsorted(agents.offsets, agent_idx, side="right") - 1
    sizes = np.bincount(scene_of, minlength=count).astype(np.int64)
    offsets = _offsets(sizes)
    local_agent = agent_idx - agents.offsets[scene_of]
    edges = []
    for i in range(count):
        p0, p1 = offsets[i], offsets[i + 1]
        agent_cur, agent_ok = _current(agents, i, cur)
        e = _radius_edges(start[p0:p1], agent_cur, agent_ok, radius)
        edges.append(e[:, local_agent[p0:p1][e[0]] != e[1]])
    fields.items("proxy", "num_nodes", [int(n) for n in sizes])
    fields.tensor("proxy", "position", start.astype(np.float32, copy=False), sizes)
    fields.tensor("proxy", "vector", vec.astype(np.float32, copy=False), sizes)
    fields.tensor("proxy", "agent_index", local_agent.astype(np.int64), sizes)
    fields.tensor("proxy", "time_step", (k + 1).astype(np.int64), sizes)
    fields.tensor("proxy", "agent_type", agents.type[agent_idx], sizes)
    _edge_field(fields, ("proxy", "to", "agent"), edges)
