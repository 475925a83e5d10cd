"""DenseTNT's polyline subgraph: attention inside every polyline, then a max-pool.

Each polyline's vectors ``[L, D]`` (zero-padded input vectors of width ``D``) go
through two node MLPs and ``depth`` layers of::

    h = LayerNorm(ReLU(MultiHeadSelfAttention(h)) + h)

(2 heads, attention only among the vectors of one polyline), and the polyline feature is
the max-pool of its vectors, ``[P, D]``. All polylines of a batch are processed at once
as a dense ``[P, L_max, D]`` kernel with a mask, which on real batches is faster than
the same attention as message passing over each polyline's complete graph (measured by
``benchmarks/densetnt_subgraph_kernels.py``; docs/performance.md).

Padding (``pad_length``): the official code pads every polyline of a scene to the
scene's longest one and lets the padded rows take part: they go through the MLPs (so
they are no longer zero), attend (as queries) to every row, padded or not, of the padded
length, and enter the max-pool; real rows never attend to padded ones. Given the
padded length of each polyline, this module reproduces that; without it (the clean
default) padded rows are ignored everywhere.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.utils import to_dense_batch

from fokd_pyg.nn.densetnt.layers import DenseAttention, mlp

__all__ = ["PolylineSubgraph"]


class PolylineSubgraph(nn.Module):
    """Polyline encoder (see the module docstring).

    Args:
        dim: Vector and feature width ``D``.
        depth: Attention layers.
        num_heads: Heads of each attention layer.
        key_bias: Use the key bias (False with the official padding: see
            :class:`~fokd_pyg.nn.densetnt.layers.DenseAttention`).
    """

    def __init__(
        self, dim: int = 128, depth: int = 3, num_heads: int = 2, key_bias: bool = True
    ) -> None:
        super().__init__()
        self.layer_0 = mlp(dim)
        self.layer_0_again = mlp(dim)
        self.layers = nn.ModuleList(DenseAttention(dim, num_heads, key_bias) for _ in range(depth))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(depth))

    def forward(
        self,
        vectors: Tensor,
        polyline: Tensor,
        num_polylines: int,
        pad_length: Tensor | None = None,
    ) -> Tensor:
        """Encode polylines.

        Args:
            vectors: ``[V, D]`` vector features, grouped by polyline (``polyline``
                non-decreasing).
            polyline: ``[V]`` long polyline of every vector; every polyline in
                ``[0, num_polylines)`` owns at least one vector.
            num_polylines: ``P``.
            pad_length: ``[P]`` long, the padded length of every polyline (at least its
                own length): padded rows take part as in the official code; None: they
                are ignored.

        Returns:
            ``[P, D]`` polyline features.
        """
        x, real = to_dense_batch(vectors, polyline, batch_size=num_polylines)  # [P, L, D]
        bias = None
        if pad_length is None:
            rows = real
            keys = real.unsqueeze(1) & real.unsqueeze(2)  # [P, L, L]
        else:
            steps = torch.arange(x.shape[1], device=x.device)
            if pad_length.numel() and int(pad_length.max()) > x.shape[1]:
                width = int(pad_length.max())
                x = torch.cat([x, x.new_zeros(x.shape[0], width - x.shape[1], x.shape[2])], 1)
                real = torch.cat([real, real.new_zeros(real.shape[0], width - real.shape[1])], 1)
                steps = torch.arange(width, device=x.device)
            rows = steps < pad_length.unsqueeze(-1)  # [P, L]
            # the official additive mask: -10000 off [:len, :len], so that real rows see
            # the real rows and padded rows every row of the padded length
            keys = rows.unsqueeze(1) & rows.unsqueeze(2)
            bias = (~(real.unsqueeze(1) & real.unsqueeze(2))).to(x.dtype) * -10000.0
        h = self.layer_0_again(self.layer_0(x))
        for attention, norm in zip(self.layers, self.norms):
            h = norm(torch.relu(attention(h, h, keys, bias)) + h)
        h = h.masked_fill(~rows.unsqueeze(-1), float("-inf"))
        return h.max(dim=1).values
