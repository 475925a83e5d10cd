"""VectorNet's polyline subgraph: node MLP, max-pool over the polyline, concatenation.

One layer maps every vector ``v_i`` of a polyline to (Gao et al. 2020, Eq. 1-2)::

    v_i' = concat(g_enc(v_i), maxpool_{j in polyline(i)} g_enc(v_j))

with ``g_enc = ReLU(LayerNorm(Linear(.)))`` of width ``H``, so a layer's output has
``2 H`` channels. After the last layer the polyline feature is the max-pool of its
vectors' features, ``[P, 2 H]``, L2-normalised (as the paper does before the global
graph). Max-pools are :func:`torch_geometric.utils.scatter` (``reduce="max"``) over the
vector-to-polyline index: one whole-batch operation, no loop over polylines.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.utils import scatter

__all__ = ["PolylineSubgraph"]


class PolylineSubgraph(nn.Module):
    """Polyline encoder (3 layers in the paper).

    Args:
        in_dim: Vector feature size ``F``.
        hidden_dim: Width ``H`` of every node MLP; the polyline feature has ``2 H``.
        num_layers: Subgraph layers.
    """

    def __init__(self, in_dim: int, hidden_dim: int = 64, num_layers: int = 3) -> None:
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {num_layers}")
        self.hidden_dim = hidden_dim
        self.layers = nn.ModuleList(
            nn.Sequential(
                nn.Linear(in_dim if i == 0 else 2 * hidden_dim, hidden_dim),
                nn.LayerNorm(hidden_dim),
                nn.ReLU(inplace=True),
            )
            for i in range(num_layers)
        )

    @property
    def out_dim(self) -> int:
        return 2 * self.hidden_dim

    def forward(self, features: Tensor, polyline: Tensor, num_polylines: int) -> Tensor:
        """Encode polylines.

        Args:
            features: ``[V, F]`` vector features.
            polyline: ``[V]`` long polyline of every vector; every polyline in
                ``[0, num_polylines)`` must own at least one vector.
            num_polylines: ``P``.

        Returns:
            ``[P, 2 H]`` unit-norm polyline features.
        """
        x = features
        for layer in self.layers:
            h = layer(x)  # [V, H]
            pooled = scatter(h, polyline, dim=0, dim_size=num_polylines, reduce="max")
            x = torch.cat([h, pooled[polyline]], dim=-1)  # [V, 2H]
        out = scatter(x, polyline, dim=0, dim_size=num_polylines, reduce="max")
        return F.normalize(out, p=2.0, dim=-1)
