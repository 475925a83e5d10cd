"""DenseTNT's building blocks: the node MLP, the residual-concatenation head, dense
masked attention and the goal encoder conditioned on the agent.

* :func:`mlp`: ``ReLU(LayerNorm(Linear(x)))`` (DenseTNT's ``MLP``);
* :class:`ResCatHead`: ``Linear([x, mlp(x)])`` (DenseTNT's ``DecoderResCat``);
* :class:`DenseAttention`: multi-head scaled dot-product attention on padded
  ``[B, Q, D]`` queries and ``[B, S, D]`` keys with a boolean mask (self-attention inside
  polylines, the A2L fusion and every cross-attention of the decoder);
* :class:`PointSubGraph`: goal encoder, 2-D points with half of the agent's feature
  concatenated before the second and third layers.

DenseTNT's self-attention drops the key bias (it uses only the key weight); a key bias
adds ``q . b`` to every score of a query, which its softmax removes, so here the key
projections keep their bias (same parameters, same outputs) except where the official
padding is reproduced (``key_bias=False``), whose ``-10000`` masks round the scores.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["DenseAttention", "PointSubGraph", "ResCatHead", "mlp"]


def mlp(in_dim: int, out_dim: int | None = None) -> nn.Sequential:
    """``ReLU(LayerNorm(Linear(in_dim, out_dim)))``; ``out_dim`` defaults to ``in_dim``."""
    out_dim = in_dim if out_dim is None else out_dim
    return nn.Sequential(nn.Linear(in_dim, out_dim), nn.LayerNorm(out_dim), nn.ReLU())


class ResCatHead(nn.Module):
    """``Linear([x, mlp(x)])``: a residual head that concatenates instead of adding.

    Args:
        hidden_dim: Width of the MLP.
        in_dim: Input width.
        out_dim: Output width.
    """

    def __init__(self, hidden_dim: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.mlp = mlp(in_dim, hidden_dim)
        self.fc = nn.Linear(hidden_dim + in_dim, out_dim)

    def forward(self, x: Tensor, hidden: list[Tensor] | None = None) -> Tensor:
        """``x [..., in_dim]`` -> ``[..., out_dim]``; ``hidden`` (a list) receives the MLP
        output ``[..., hidden_dim]``."""
        h = self.mlp(x)
        if hidden is not None:
            hidden.append(h)
        return self.fc(torch.cat([x, h], dim=-1))


class DenseAttention(nn.Module):
    """Multi-head attention on padded batches (DenseTNT's ``GlobalGraph`` /
    ``CrossAttention``), scores ``q . k / sqrt(head_dim)``.

    Args:
        dim: Query, key and value width ``D`` (input and output).
        num_heads: Heads; each has width ``D / num_heads``.
        key_bias: Add the key projection's bias (it cancels in the softmax, except for
            rounding next to an additive mask; the official self-attention drops it).
    """

    def __init__(self, dim: int, num_heads: int = 1, key_bias: bool = True) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not a multiple of num_heads {num_heads}")
        self.num_heads, self.head_dim, self.key_bias = num_heads, dim // num_heads, key_bias
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)

    def _split(self, x: Tensor) -> Tensor:
        return x.view(*x.shape[:-1], self.num_heads, self.head_dim).transpose(-3, -2)

    def forward(
        self,
        query: Tensor,
        key: Tensor,
        mask: Tensor | None = None,
        score_bias: Tensor | None = None,
    ) -> Tensor:
        """Attend.

        Args:
            query: ``[B, Q, D]``.
            key: ``[B, S, D]`` keys (also the values).
            mask: ``[B, S]`` or ``[B, Q, S]`` bool, the keys each query may see (all when
                None). A query that sees no key gets a zero output.
            score_bias: ``[B, Q, S]`` added to the scores of every head (an additive
                mask, as the official code's ``-10000``).

        Returns:
            ``[B, Q, D]``.
        """
        q = self._split(self.query(query) / math.sqrt(self.head_dim))  # [B, H, Q, d]
        k = self._split(F.linear(key, self.key.weight, self.key.bias if self.key_bias else None))
        v = self._split(self.value(key))  # [B, H, S, d]
        scores = q @ k.transpose(-1, -2)  # [B, H, Q, S]
        if score_bias is not None:
            scores = scores + score_bias.unsqueeze(1)
        if mask is not None:
            allowed = (mask.unsqueeze(1) if mask.dim() == 2 else mask).unsqueeze(1)
            scores = scores.masked_fill(~allowed, float("-inf"))
        weights = torch.softmax(scores, dim=-1)
        if mask is not None:
            weights = weights.nan_to_num(0.0)  # rows without a key
        out = (weights @ v).transpose(-3, -2)  # [B, Q, H, d]
        return out.reshape(*out.shape[:-2], -1)


class PointSubGraph(nn.Module):
    """Goal encoder: ``[G, 2]`` goals of one agent, conditioned on its feature ``[D]``.

    Layers ``MLP(2, D/2)``, ``MLP(D, D/2)``, ``MLP(D, D)``; the second and third read
    ``[h, a]`` with ``a`` the first ``D / 2`` channels of the agent's feature.

    Args:
        dim: ``D``.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.layers = nn.ModuleList([mlp(2, dim // 2), mlp(dim, dim // 2), mlp(dim, dim)])

    def forward(self, goals: Tensor, agent: Tensor) -> Tensor:
        """``goals [G, 2]``, ``agent [D]`` -> ``[G, D]``."""
        a = agent[: self.dim // 2].expand(goals.shape[0], -1)
        h = self.layers[0](goals)
        for layer in self.layers[1:]:
            h = layer(torch.cat([h, a], dim=-1))
        return h
