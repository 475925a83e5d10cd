"""LaneGCN's lane convolution: the map network and the map-to-map (M2M) block.

One :class:`LaneConvLayer` is ``relu(out(relu(norm(Y))) + X)`` with the lane convolution

``Y = X W_0 + sum_r A_r X W_r``

over the 14 relations of :mod:`~fokd_pyg.nn.lanegcn.lane_graph` (``A_r`` sums, no
normalisation): the function of :class:`torch_geometric.nn.RGCNConv` with
``aggr="add"``, no bias, its ``root`` weight as ``W_0`` and ``weight[r]`` as ``W_r`` (each
``[D, D]``, applied as ``x @ W``, the transpose of an ``nn.Linear`` weight). The layer
keeps an ``RGCNConv`` for its parameters (their names are those the official weights
map to) and computes ``Y`` with :func:`relation_conv`, which multiplies ``A_r X`` by
``W_r`` only on the rows of the nodes that receive a relation-``r`` edge (``RGCNConv``
multiplies all ``L`` rows for every relation). A relation with no edge contributes
nothing, so a scene without lane -> lane edges still runs (the official map network
instead returns no node at all when the batch has no ``2^(S-1)``-step path).

:class:`LaneConvStack` is four such layers: M2M is one, and :class:`MapNet` is the node
embedding ``relu(PointEmbed(ctr) + PointEmbed(feat))`` followed by another.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn import RGCNConv

from fokd_pyg.nn.lanegcn.layers import LinearNorm, PointEmbed, RowNorm

__all__ = [
    "LaneConvLayer",
    "LaneConvStack",
    "MapNet",
    "RelationEdges",
    "relation_conv",
    "relation_edges",
]


class RelationEdges(NamedTuple):
    """The ``E_r`` edges of one relation, grouped by the ``U_r`` nodes they reach.

    Attributes:
        source: ``[E_r]`` sending node of every edge.
        slot: ``[E_r]`` index into ``target`` of the edge's receiving node.
        target: ``[U_r]`` the distinct receiving nodes, ascending.
    """

    source: Tensor
    slot: Tensor
    target: Tensor


def relation_edges(
    edge_index: Tensor, edge_type: Tensor, num_relations: int
) -> list[RelationEdges | None]:
    """Split ``edge_index [2, E]`` (source, receiving node) by ``edge_type [E]``.

    Returns:
        One :class:`RelationEdges` per relation ``0 .. num_relations - 1``, None for a
        relation without edges. Computed once per forward and shared by every layer.
    """
    order = torch.argsort(edge_type, stable=True)
    counts = torch.bincount(edge_type, minlength=num_relations).tolist()
    sources = edge_index[0, order].split(counts)
    targets = edge_index[1, order].split(counts)
    out: list[RelationEdges | None] = []
    for source, target in zip(sources, targets, strict=True):
        if source.numel() == 0:
            out.append(None)
            continue
        nodes, slot = torch.unique(target, return_inverse=True)
        out.append(RelationEdges(source, slot, nodes))
    return out


def relation_conv(
    x: Tensor, relations: list[RelationEdges | None], weight: Tensor, root: Tensor
) -> Tensor:
    """``Y = X W_0 + sum_r A_r X W_r`` for ``x [L, D_in]``.

    Per relation the messages ``x[source]`` are summed into one row per receiving node
    (``[U_r, D_in]``), multiplied by ``W_r`` and added to those nodes' rows of ``Y``.

    Args:
        x: ``[L, D_in]`` node features.
        relations: :func:`relation_edges` of the lane graph (``R`` entries).
        weight: ``[R, D_in, D_out]`` relation weights ``W_r``.
        root: ``[D_in, D_out]`` self weight ``W_0``.

    Returns:
        ``[L, D_out]``.
    """
    out = x @ root
    for w, rel in zip(weight.unbind(0), relations, strict=True):
        if rel is None:
            continue
        summed = x.new_zeros(rel.target.shape[0], x.shape[1])
        summed = summed.index_add_(0, rel.slot, x.index_select(0, rel.source))
        out = out.index_add_(0, rel.target, summed @ w)
    return out


class LaneConvLayer(nn.Module):
    """One residual lane-convolution layer: ``[L, D] -> [L, D]``.

    Args:
        dim: Width ``D``.
        num_relations: Relations (14 for 6 dilations).
    """

    def __init__(self, dim: int, num_relations: int) -> None:
        super().__init__()
        self.conv = RGCNConv(dim, dim, num_relations=num_relations, aggr="add", bias=False)
        self.norm = RowNorm(dim)
        self.out = LinearNorm(dim, dim, act=False)

    def forward(
        self,
        x: Tensor,
        edge_index: Tensor,
        edge_type: Tensor,
        relations: list[RelationEdges | None] | None = None,
    ) -> Tensor:
        """``x [L, D]``; ``edge_index [2, E]`` (source, aggregating node); ``edge_type [E]``;
        ``relations``: their :func:`relation_edges`, when already computed."""
        if relations is None:
            relations = relation_edges(edge_index, edge_type, self.conv.num_relations)
        y = relation_conv(x, relations, self.conv.weight, self.conv.root)
        return F.relu(self.out(F.relu(self.norm(y))) + x)


class LaneConvStack(nn.Module):
    """``num_layers`` :class:`LaneConvLayer` s (LaneGCN's M2M block): ``[L, D] -> [L, D]``.

    Args:
        dim: Width ``D``.
        num_relations: Relations of the lane graph.
        num_layers: Layers (4).
    """

    def __init__(self, dim: int, num_relations: int, num_layers: int = 4) -> None:
        super().__init__()
        self.num_relations = num_relations
        self.layers = nn.ModuleList([LaneConvLayer(dim, num_relations) for _ in range(num_layers)])

    def forward(
        self,
        x: Tensor,
        edge_index: Tensor,
        edge_type: Tensor,
        relations: list[RelationEdges | None] | None = None,
    ) -> Tensor:
        """As :meth:`LaneConvLayer.forward`, the relations split once for all layers."""
        if relations is None:
            relations = relation_edges(edge_index, edge_type, self.num_relations)
        for layer in self.layers:
            x = layer(x, edge_index, edge_type, relations)
        return x


class MapNet(nn.Module):
    """LaneGCN's map network: lane-node features from the lane graph alone.

    ``relu(pos_embed(ctr) + vec_embed(feat))`` (each a :class:`~.layers.PointEmbed`
    without the final ReLU), then a :class:`LaneConvStack`.

    Args:
        dim: Width ``D``.
        num_relations: Relations of the lane graph.
        num_layers: Lane-convolution layers (4).
    """

    def __init__(self, dim: int, num_relations: int, num_layers: int = 4) -> None:
        super().__init__()
        self.pos_embed = PointEmbed(dim, act=False)
        self.vec_embed = PointEmbed(dim, act=False)
        self.conv = LaneConvStack(dim, num_relations, num_layers)

    def forward(
        self,
        ctr: Tensor,
        feat: Tensor,
        edge_index: Tensor,
        edge_type: Tensor,
        relations: list[RelationEdges | None] | None = None,
    ) -> Tensor:
        """``ctr, feat [L, 2]`` midpoints and segment vectors -> node features ``[L, D]``
        (``relations`` as :meth:`LaneConvStack.forward`)."""
        x = F.relu(self.pos_embed(ctr) + self.vec_embed(feat))
        return self.conv(x, edge_index, edge_type, relations)
