"""LaneGCN's lane graph from a scene graph's ``lane`` nodes and lane -> lane edges.

Nodes. LaneGCN's map nodes are the segments of the lane centrelines, each at its
midpoint with the segment vector as feature. The library's ``lane`` nodes are such
segments (``position`` the start, ``vector`` end minus start), so each becomes one node:
``ctr = position + vector / 2``, ``feat = vector``, and the four attributes LaneGCN's
actor-to-map block reads, ``meta = (turn == LEFT, turn == RIGHT, traffic_control,
is_intersection)``.

Relations. LaneGCN sums 14 relations: ``pre_k`` and ``suc_k`` at dilations ``2^k``
(``k = 0 .. num_scales - 1``) and ``left`` / ``right``. With ``S`` the successor matrix
(``S[a, b] = 1`` when segment ``b`` follows segment ``a``, the graph's
``('lane', 'successor', 'lane')`` edges), ``pre_k`` lets each node read the node
``2^k`` steps *before* it (``A_pre = S^T``) and ``suc_k`` the node ``2^k`` steps *after*
it, from the sparsity pattern of ``S^(2^k)`` (repeated squaring, :func:`dilated_relations`;
stored with the graph when it was built with ``lane_dilations``, :func:`successor_powers`).
The names mean what they say, as in the official code, whose ``pre`` pairs are
``u = idcs[1:]``, ``v = idcs[:-1]`` with ``u`` summing ``W feat[v]``: under ``pre`` a node
reads the node before it (a three-lane chain test pins it);
``left`` / ``right`` let a node read its left / right neighbour. The graph's
``predecessor`` edges (the reverse of ``successor`` in every source of the library) are
checked but not read: LaneGCN's ``pre`` relations are the transpose of its ``suc`` ones.

Messages follow PyG's ``edge_index = [source, target]`` (the target aggregates), so:
``pre_k`` edges are the pairs ``(a, b)`` of ``S^(2^k)`` as they are, ``suc_k`` edges the
same pairs flipped, ``left`` / ``right`` the graph's edges flipped. The relation index
of an edge (the ``edge_type`` of :class:`torch_geometric.nn.RGCNConv`) follows
:func:`relation_names`: ``pre_0, suc_0, ..., pre_{S-1}, suc_{S-1}, left, right``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from fokd_pyg.lane_dilations import coalesce, dilated_relations, dilated_successor_types
from fokd_pyg.scene import LANE_EDGE_TYPES, TurnDirection

__all__ = [
    "LaneNodes",
    "check_lane_edges",
    "dilated_relations",
    "lane_nodes",
    "lane_relations",
    "node_batch",
    "num_scenes",
    "relation_names",
    "scene_names",
    "successor_powers",
]


class LaneNodes(NamedTuple):
    """LaneGCN's map nodes of a graph or batch (``L`` lane segments).

    Attributes:
        ctr: ``[L, 2]`` segment midpoints (scene frame).
        feat: ``[L, 2]`` segment vectors.
        meta: ``[L, 4]`` ``(left turn, right turn, traffic control, intersection)``.
        batch: ``[L]`` scene of every node.
    """

    ctr: Tensor
    feat: Tensor
    meta: Tensor
    batch: Tensor


def relation_names(num_scales: int) -> list[str]:
    """Names of the relations in ``edge_type`` order (``pre0, suc0, ..., left, right``)."""
    names = [f"{kind}{k}" for k in range(num_scales) for kind in ("pre", "suc")]
    return [*names, "left", "right"]


def scene_names(data: HeteroData) -> list[str]:
    """The ``scene_id`` of every scene of a graph or batch (``"<unknown>"`` without one)."""
    ids = getattr(data, "scene_id", None)
    if ids is None:
        return ["<unknown>"] * num_scenes(data)
    return [str(i) for i in ids] if isinstance(ids, (list, tuple)) else [str(ids)]


def num_scenes(data: HeteroData) -> int:
    """Number of scenes of a graph (1) or batch."""
    return int(getattr(data, "num_graphs", 1) or 1)


def node_batch(data: HeteroData, node_type: str) -> Tensor:
    """``[M]`` scene index of every ``node_type`` node (zeros for a single graph)."""
    store = data[node_type]
    if "batch" in store:
        return store.batch
    device = data["agent"].x.device
    return torch.zeros(store.num_nodes or 0, dtype=torch.long, device=device)


def lane_nodes(data: HeteroData) -> LaneNodes:
    """The :class:`LaneNodes` of ``data`` (see the module docstring)."""
    lane = data["lane"]
    position, vector = lane.position, lane.vector
    meta = torch.stack(
        [
            lane.turn_direction == TurnDirection.LEFT,
            lane.turn_direction == TurnDirection.RIGHT,
            lane.traffic_control.bool(),
            lane.is_intersection.bool(),
        ],
        dim=-1,
    ).to(position.dtype)
    return LaneNodes(position + 0.5 * vector, vector, meta, node_batch(data, "lane"))


def _edges(data: HeteroData, relation: str) -> Tensor:
    key = ("lane", relation, "lane")
    if key in data.edge_types:
        return data[key].edge_index
    return torch.zeros(2, 0, dtype=torch.long, device=data["agent"].x.device)


def check_lane_edges(data: HeteroData) -> None:
    """Refuse lane -> lane edges that leave their scene's lane nodes.

    An index outside ``[0, L)``, or (in a batch) an edge whose two ends lie in different
    scenes, points to a lane node its scene lacks.

    Raises:
        ValueError: Naming the scene, the edge type and the offending edge.
    """
    num = data["lane"].num_nodes or 0
    batch = node_batch(data, "lane")
    names = scene_names(data)
    for relation in LANE_EDGE_TYPES:
        edges = _edges(data, relation)
        if edges.numel() == 0:
            continue
        inside = (edges >= 0) & (edges < num)
        bad = ~inside.all(0)
        if not bad.any() and num > 0:
            bad = batch[edges[0]] != batch[edges[1]]
        if not bad.any():
            continue
        e = int(bad.nonzero()[0, 0])
        src, dst = int(edges[0, e]), int(edges[1, e])
        anchor = src if 0 <= src < num else dst if 0 <= dst < num else None
        scene = int(batch[anchor]) if anchor is not None else (len(names) - 1 if src >= 0 else 0)
        raise ValueError(
            f"LaneGCN: scene {names[min(scene, len(names) - 1)]!r}: edge type "
            f"('lane', {relation!r}, 'lane') has an edge {src} -> {dst} to a lane node the "
            f"scene lacks ({num} lane nodes in the batch)"
        )


def successor_powers(data: HeteroData, num_scales: int) -> list[Tensor]:
    """The patterns of ``S, S^2, ..., S^(2^(num_scales - 1))`` of the successor matrix of
    ``data``'s lanes (:func:`~fokd_pyg.lane_dilations.dilated_relations`): read from the
    graph when it stores them (built with ``lane_dilations >= num_scales``), else
    computed. Either way the same tensors."""
    num = data["lane"].num_nodes or 0
    successor = _edges(data, "successor")
    stored = dilated_successor_types(num_scales)
    if all(key in data.edge_types for key in stored):
        return [coalesce(successor, num), *(data[key].edge_index for key in stored)]
    return dilated_relations(successor, num, num_scales)


def lane_relations(
    data: HeteroData, num_scales: int, lateral: bool = True
) -> tuple[Tensor, Tensor]:
    """LaneGCN's relations over the ``lane`` nodes of ``data``, for ``RGCNConv``.

    Args:
        data: A scene graph or a batch of them.
        num_scales: Dilations of the ``pre`` / ``suc`` relations.
        lateral: Read the ``left`` / ``right`` edges; False leaves those two relations
            empty (the ablation of the lateral edges: the weights stay, no message uses
            them).

    Returns:
        ``edge_index [2, E]`` (source, aggregating node) and ``edge_type [E]`` (index into
        :func:`relation_names`); see the module docstring.
    """
    num = data["lane"].num_nodes or 0
    index, types = [], []
    for k, pairs in enumerate(successor_powers(data, num_scales)):
        index += [pairs, pairs.flip(0)]
        types += [2 * k, 2 * k + 1]
    for r, relation in enumerate(("left", "right")):
        edges = _edges(data, relation)
        index.append(coalesce(edges, num).flip(0) if lateral else edges[:, :0])
        types.append(2 * num_scales + r)
    edge_type = torch.cat(
        [
            torch.full((e.shape[1],), t, dtype=torch.long, device=e.device)
            for e, t in zip(index, types)
        ]
    )
    return torch.cat(index, dim=1), edge_type
