"""LaneGCN's lane convolution: the map network and the map-to-map (M2M) block.

One :class:`LaneConvLayer` is ``relu(out(relu(norm(Y))) + X)`` with the lane convolution

``Y = X W_0 + sum_r A_r X W_r``

over the 14 relations of :mod:`~fokd_pyg.nn.lanegcn.lane_graph` (``A_r`` sums, no
normalisation): exactly :class:`torch_geometric.nn.RGCNConv` with ``aggr="add"``, no
bias, its ``root`` weight as ``W_0`` and ``weight[r]`` as ``W_r`` (each ``[D, D]``, applied
as ``x @ W``, the transpose of an ``nn.Linear`` weight). A relation with no edge
contributes nothing, so a scene without lane -> lane edges still runs (the official map
network instead returns no node at all when the batch has no ``2^(S-1)``-step path).

:class:`LaneConvStack` is four such layers: M2M is one, and :class:`MapNet` is the node
embedding ``relu(PointEmbed(ctr) + PointEmbed(feat))`` followed by another.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn import RGCNConv

from fokd_pyg.nn.lanegcn.layers import LinearNorm, PointEmbed, RowNorm

__all__ = ["LaneConvLayer", "LaneConvStack", "MapNet"]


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

    def forward(self, x: Tensor, edge_index: Tensor, edge_type: Tensor) -> Tensor:
        """``x [L, D]``; ``edge_index [2, E]`` (source, aggregating node); ``edge_type [E]``."""
        h = F.relu(self.norm(self.conv(x, edge_index, edge_type)))
        return F.relu(self.out(h) + x)


class LaneConvStack(nn.Module):
    """``num_layers`` :class:`LaneConvLayer` s (LaneGCN's M2M block): ``[L, D] -> [L, D]``.

    Args:
        dim: Width ``D``.
        num_relations: Relations of the lane graph.
        num_layers: Layers (4).
    """

    def __init__(self, dim: int, num_relations: int, num_layers: int = 4) -> None:
        super().__init__()
        self.layers = nn.ModuleList([LaneConvLayer(dim, num_relations) for _ in range(num_layers)])

    def forward(self, x: Tensor, edge_index: Tensor, edge_type: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x, edge_index, edge_type)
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

    def forward(self, ctr: Tensor, feat: Tensor, edge_index: Tensor, edge_type: Tensor) -> Tensor:
        """``ctr, feat [L, 2]`` midpoints and segment vectors -> node features ``[L, D]``."""
        x = F.relu(self.pos_embed(ctr) + self.vec_embed(feat))
        return self.conv(x, edge_index, edge_type)
