"""``Scene -> HeteroData``: the one place scenes become PyG graphs.

(The graph cache builds a shard's graphs together with
:func:`fokd_pyg.data.shard_build.build_encoded_shard`, whose stored graphs equal these
bit for bit; a change here must be made there too, and its tests compare the two.)

The scene frame is HiVT's: the origin is the reference agent's (the AV, else the focal
agent) position at the last observed step ``T_obs - 1``, rotated so that its last
observed displacement points along +x.

Node types (``N`` agents, ``L`` lane segments, ``P`` proxies):

* ``agent``: ``x [N, T_obs, 2]`` per-step displacements (zero at ``t = 0`` and where
  ``t`` or ``t - 1`` is unobserved); ``pos [N, T_obs, 2]`` observed positions (zero where
  unobserved); ``padding_mask [N, T]`` True where unobserved (the whole future is masked
  for an agent missing at the current step or with fewer than two observed steps);
  ``bos_mask [N, T_obs]``; ``heading [N]`` angle of the last two observed points (0 with
  fewer than two); ``type [N]``; ``y [N, T_fut, 2]`` future position minus the current
  one, scene frame, zero where masked; ``is_focal``/``is_av [N]``; ``is_scored [N]``
  (the scene's scored agents, the focal one always); ``focal_index [1]``;
  ``track_index [N]`` index of the agent in the source scene.
* ``lane`` (map; teacher only): ``position [L, 2]`` segment start, ``vector [L, 2]``,
  ``is_intersection``, ``turn_direction``, ``traffic_control``, ``lane_id [L]``.
* ``proxy`` (mapless; student): one node per observed displacement of an agent track,
  ``position [P, 2]`` its start, ``vector [P, 2]``, ``agent_index [P]`` source agent,
  ``time_step [P]`` step at which the displacement ends, ``agent_type [P]``.

Edge types: ``('lane', 'to', 'agent')`` and ``('proxy', 'to', 'agent')`` join a node to
every agent observed at the current step whose current position lies strictly closer
than ``radius`` to the node's ``position``. The lane-graph relations
(``successor``, ``predecessor``, ``left``, ``right``) become ``('lane', REL, 'lane')``
edges, always present (empty where the source has none); with ``lane_dilations`` also
the dilated successor relations ``('lane', 'successor_2', 'lane')``, ... (LaneGCN's).

A proxy never links to its own agent: the agent's own track already reaches it through
its temporal encoder, and the proxies stand in for the map the agent has *not* driven
(other agents' tracks show where lanes go). Only observed steps feed any input; future
positions reach only ``y``.
"""

from __future__ import annotations

import copy
from collections import defaultdict
from typing import Any

import numpy as np
import torch
from torch_geometric.data import HeteroData

from fokd_pyg.lane_dilations import dilated_relations, dilated_successor_types
from fokd_pyg.scene import LANE_EDGE_TYPES, Scene

__all__ = ["SceneGraph", "agent_arrays", "build_graph", "mapless", "scene_frame"]


class SceneGraph(HeteroData):
    """``HeteroData`` whose per-node indices into agents survive batching.

    ``agent.focal_index`` and ``proxy.agent_index`` are offset by the number of agents
    of the preceding graphs when graphs are collated.
    """

    def __inc__(self, key: str, value: Any, store: Any = None, *args: Any, **kwargs: Any) -> Any:
        if key in ("focal_index", "agent_index") and store is not None:
            return self["agent"].num_nodes
        return super().__inc__(key, value, store, *args, **kwargs)


def _store(data: SceneGraph, key: str | tuple[str, str, str]) -> Any:
    """``data[key]`` with PyG's attribute-kind cache created up front.

    A PyG storage looks that cache up on every assignment and, until its first query
    creates it, misses it through a raised and caught ``AttributeError``: most of what
    setting an attribute costs. This creates the same empty cache PyG would.
    """
    store = data[key]
    if "_cached_attr" not in store.__dict__:
        store._cached_attr = defaultdict(set)
    return store


def scene_frame(scene: Scene) -> tuple[np.ndarray, float]:
    """Origin ``[2]`` and rotation angle of the scene frame (HiVT convention).

    The reference agent is the AV when the scene has one, else the focal agent; the
    angle is that of its last observed displacement before the current step (0 when it
    has none).
    """
    ref = scene.av if scene.av is not None else scene.focal
    cur = scene.historical_steps - 1
    origin = scene.positions[ref, cur].astype(np.float64)
    earlier = np.flatnonzero(scene.valid[ref, :cur])
    if earlier.size == 0:
        return origin, 0.0
    delta = origin - scene.positions[ref, earlier[-1]]
    return origin, float(np.arctan2(delta[1], delta[0]))


def _to_frame(points: np.ndarray, origin: np.ndarray, cos: float, sin: float) -> np.ndarray:
    """Points ``[..., 2]`` in the scene frame (translate, then rotate by -theta)."""
    p = points - origin
    out = np.empty(p.shape, np.float32)
    out[..., 0] = p[..., 0] * cos + p[..., 1] * sin
    out[..., 1] = -p[..., 0] * sin + p[..., 1] * cos
    return out


def _radius_edges(
    node_pos: np.ndarray, agent_pos: np.ndarray, agent_ok: np.ndarray, radius: float
) -> np.ndarray:
    """``[2, E]`` (node, agent) pairs with ``|node - agent| < radius``, agents in ``agent_ok``."""
    agents = np.flatnonzero(agent_ok)
    if node_pos.shape[0] == 0 or agents.size == 0:
        return np.zeros((2, 0), np.int64)
    # Per-axis differences [num_nodes, A]: several times faster than an einsum over a
    # [num_nodes, A, 2] difference array.
    at = agent_pos[agents]
    dx = node_pos[:, 0, None] - at[None, :, 0]
    dy = node_pos[:, 1, None] - at[None, :, 1]
    src, dst = np.nonzero(dx * dx + dy * dy < radius * radius)
    edges = np.empty((2, src.size), np.int64)
    edges[0], edges[1] = src, agents[dst]
    return edges


def build_graph(
    scene: Scene,
    radius: float = 50.0,
    proxy_stride: int = 1,
    with_lanes: bool = True,
    with_proxies: bool = True,
    prune_lanes: bool = True,
    validate: bool = True,
    lane_dilations: int = 0,
) -> SceneGraph:
    """Turn a scene into a :class:`SceneGraph` (see the module docstring for fields).

    Args:
        scene: The scene (world frame).
        radius: Lane/proxy-to-agent edge radius in metres (strict ``<``).
        proxy_stride: Keep every ``proxy_stride``-th displacement of a track, counted
            back from the current step (the latest one is always kept).
        with_lanes: Build ``lane`` nodes (the teacher's map).
        with_proxies: Build ``proxy`` nodes (the student's map substitute).
        prune_lanes: Drop lane segments that link to no agent.
        validate: Run :meth:`Scene.validate` first.
        lane_dilations: With ``n > 1``, also store the patterns of the powers ``S^2 ..
            S^(2^(n - 1))`` of the (kept) successor matrix as lane -> lane edge types
            :func:`~fokd_pyg.lane_dilations.dilated_successor_types` (LaneGCN's dilated
            relations, read instead of computed every forward); 0: none.
    """
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    if proxy_stride < 1:
        raise ValueError(f"proxy_stride must be >= 1, got {proxy_stride}")
    if validate:
        scene.validate()
    t_obs = scene.historical_steps
    cur = t_obs - 1
    keep = np.flatnonzero(scene.valid[:, :t_obs].any(axis=1))
    valid = scene.valid[keep]
    origin, theta = scene_frame(scene)
    cos, sin = float(np.cos(theta)), float(np.sin(theta))
    pos = _to_frame(scene.positions[keep].astype(np.float64), origin, cos, sin)
    pos[~valid] = 0.0

    data = SceneGraph()
    data.scene_id = str(scene.scene_id)
    data.origin = torch.from_numpy(origin.astype(np.float32).reshape(1, 2))
    data.theta = torch.from_numpy(np.array([theta], np.float32))
    _agent_nodes(data, scene, keep, pos, valid)

    agent_cur = pos[:, cur]
    agent_ok = valid[:, cur]
    if with_lanes:
        _lane_nodes(data, scene, origin, cos, sin, agent_cur, agent_ok, radius, prune_lanes)
        _dilated_successors(data, lane_dilations)
    if with_proxies:
        _proxy_nodes(data, pos, valid, t_obs, proxy_stride, agent_cur, agent_ok, radius)
    return data


def agent_arrays(
    pos: np.ndarray, valid: np.ndarray, t_obs: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The per-agent arrays of the ``agent`` nodes, each row from its own track only (so
    the rows of several scenes can be computed at once).

    Args:
        pos: ``[N, T, 2]`` float32 scene-frame positions, zero where unobserved.
        valid: ``[N, T]`` observed steps.
        t_obs: Observed steps.

    Returns:
        ``padding_mask [N, T]``, ``x [N, T_obs, 2]``, ``bos_mask [N, T_obs]``, ``heading
        [N]`` float32 and ``y [N, T_fut, 2]`` float32 (module docstring).
    """
    n, cur = pos.shape[0], t_obs - 1
    padding = ~valid
    hist_valid = valid[:, :t_obs]
    no_future = padding[:, cur] | (hist_valid.sum(axis=1) < 2)
    padding[no_future, t_obs:] = True
    both = hist_valid[:, 1:] & hist_valid[:, :-1]
    x = np.zeros((n, t_obs, 2), np.float32)
    x[:, 1:] = np.where(both[..., None], pos[:, 1:t_obs] - pos[:, : t_obs - 1], 0.0)
    bos = np.zeros((n, t_obs), bool)
    bos[:, 0] = hist_valid[:, 0]
    bos[:, 1:] = hist_valid[:, 1:] & ~hist_valid[:, :-1]

    # Heading from the last two observed points of each track.
    steps = np.arange(t_obs)
    last = np.where(hist_valid, steps, -1).max(axis=1)
    prev = np.where(hist_valid & (steps < last[:, None]), steps, -1).max(axis=1)
    rows = np.arange(n)
    head_vec = pos[rows, last] - pos[rows, np.maximum(prev, 0)]
    heading = np.where(prev >= 0, np.arctan2(head_vec[:, 1], head_vec[:, 0]), 0.0)

    y = pos[:, t_obs:] - pos[:, cur : cur + 1]
    y[padding[:, t_obs:]] = 0.0
    return padding, x, bos, heading.astype(np.float32), np.ascontiguousarray(y, np.float32)


def _agent_nodes(
    data: SceneGraph, scene: Scene, keep: np.ndarray, pos: np.ndarray, valid: np.ndarray
) -> None:
    t_obs = scene.historical_steps
    n = keep.size
    padding, x, bos, heading, y = agent_arrays(pos, valid, t_obs)
    focal = int(np.searchsorted(keep, scene.focal))
    agent = _store(data, "agent")
    agent.num_nodes = n
    agent.x = torch.from_numpy(x)
    agent.pos = torch.from_numpy(np.ascontiguousarray(pos[:, :t_obs]))
    agent.padding_mask = torch.from_numpy(padding)
    agent.bos_mask = torch.from_numpy(bos)
    agent.heading = torch.from_numpy(heading)
    agent.type = torch.from_numpy(scene.agent_type[keep].astype(np.int64))
    agent.y = torch.from_numpy(y)
    is_focal = np.zeros(n, bool)
    is_focal[focal] = True
    agent.is_focal = torch.from_numpy(is_focal)
    is_av = np.zeros(n, bool)
    if scene.av is not None:
        is_av[int(np.searchsorted(keep, scene.av))] = True
    agent.is_av = torch.from_numpy(is_av)
    scored = scene.scored[keep] if scene.scored is not None else np.zeros(n, bool)
    agent.is_scored = torch.from_numpy(scored | is_focal)
    agent.focal_index = torch.tensor([focal], dtype=torch.long)
    agent.track_index = torch.from_numpy(keep.astype(np.int64))


def _lane_nodes(
    data: SceneGraph,
    scene: Scene,
    origin: np.ndarray,
    cos: float,
    sin: float,
    agent_cur: np.ndarray,
    agent_ok: np.ndarray,
    radius: float,
    prune: bool,
) -> None:
    start = _to_frame(scene.lane_start.astype(np.float64), origin, cos, sin)
    vec = _to_frame(scene.lane_vector.astype(np.float64), np.zeros(2), cos, sin)
    edges = _radius_edges(start, agent_cur, agent_ok, radius)
    num = start.shape[0]
    if prune:
        kept = np.zeros(num, bool)
        kept[edges[0]] = True
        index = np.flatnonzero(kept)
        remap = np.full(num, -1, np.int64)
        remap[index] = np.arange(index.size)
        edges = np.stack([remap[edges[0]], edges[1]])
    else:
        index = np.arange(num)
        remap = index
    lane = _store(data, "lane")
    lane.num_nodes = int(index.size)
    lane.position = torch.from_numpy(start[index])
    lane.vector = torch.from_numpy(vec[index])
    lane.is_intersection = torch.from_numpy(scene.is_intersection[index].astype(np.int64))
    lane.turn_direction = torch.from_numpy(scene.turn_direction[index].astype(np.int64))
    lane.traffic_control = torch.from_numpy(scene.traffic_control[index].astype(np.int64))
    lane.lane_id = torch.from_numpy(scene.lane_id[index].astype(np.int64))
    _store(data, ("lane", "to", "agent")).edge_index = torch.from_numpy(edges)
    # Every relation is present (empty when the source lacks it): PyG's collation would
    # silently drop an edge type that some graphs of a batch lack.
    for rel in LANE_EDGE_TYPES:
        rel_edges = scene.lane_edges.get(rel)
        if rel_edges is None or rel_edges.size == 0:
            _store(data, ("lane", rel, "lane")).edge_index = torch.zeros((2, 0), dtype=torch.long)
            continue
        mapped = remap[rel_edges]
        mapped = mapped[:, (mapped >= 0).all(axis=0)]
        _store(data, ("lane", rel, "lane")).edge_index = torch.from_numpy(
            np.ascontiguousarray(mapped)
        )


def _dilated_successors(data: SceneGraph, num_scales: int) -> None:
    """Store the powers of the graph's successor pattern (``lane_dilations``)."""
    if num_scales < 2:
        return
    successor = data["lane", "successor", "lane"].edge_index
    powers = dilated_relations(successor, data["lane"].num_nodes, num_scales)
    for key, edges in zip(dilated_successor_types(num_scales), powers[1:], strict=True):
        _store(data, key).edge_index = edges


def _proxy_nodes(
    data: SceneGraph,
    pos: np.ndarray,
    valid: np.ndarray,
    t_obs: int,
    stride: int,
    agent_cur: np.ndarray,
    agent_ok: np.ndarray,
    radius: float,
) -> None:
    hist = valid[:, :t_obs]
    both = hist[:, 1:] & hist[:, :-1]  # displacement ending at step t = k + 1
    steps = np.arange(1, t_obs)
    both &= ((t_obs - 1 - steps) % stride == 0)[None, :]
    agent_idx, k = np.nonzero(both)
    end_step = k + 1
    start = pos[agent_idx, k]
    vec = pos[agent_idx, end_step] - start
    edges = _radius_edges(start, agent_cur, agent_ok, radius)
    edges = edges[:, agent_idx[edges[0]] != edges[1]]
    proxy = _store(data, "proxy")
    proxy.num_nodes = int(agent_idx.size)
    proxy.position = torch.from_numpy(np.ascontiguousarray(start, dtype=np.float32))
    proxy.vector = torch.from_numpy(np.ascontiguousarray(vec, dtype=np.float32))
    proxy.agent_index = torch.from_numpy(agent_idx.astype(np.int64))
    proxy.time_step = torch.from_numpy(end_step.astype(np.int64))
    proxy.agent_type = torch.from_numpy(data["agent"].type.numpy()[agent_idx])
    _store(data, ("proxy", "to", "agent")).edge_index = torch.from_numpy(edges)


def mapless(data: HeteroData) -> HeteroData:
    """A shallow copy of ``data`` without ``lane`` nodes and their edges (test-time input)."""
    out = copy.copy(data)
    for edge_type in list(out.edge_types):
        if "lane" in (edge_type[0], edge_type[2]):
            del out[edge_type]
    if "lane" in out.node_types:
        del out["lane"]
    return out
