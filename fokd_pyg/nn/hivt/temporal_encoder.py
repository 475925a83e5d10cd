"""HiVT's temporal transformer over each agent's observed steps plus a CLS token.

Same parameters and mathematics as the official ``TemporalEncoder`` (pre-norm layers with
``nn.MultiheadAttention`` weights, a causal mask, learnable padding / CLS / positional
tokens, a final LayerNorm on the CLS output), computed in ``[N, H, T+1, D/H]`` layout: with
:func:`torch.nn.functional.scaled_dot_product_attention` in eval mode, and in training,
where the attention weights get dropout, as ``softmax(q k^T / sqrt(d) + causal) -> dropout
-> @ v`` with batched matmuls and :func:`~fokd_pyg.nn.layers.keep_mask` (on the CPU,
for heads of 8 features, faster than the fused kernel with its own ``bernoulli_``
dropout).
The last layer evaluates only the CLS query, the only output that is read.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.nn.layers import Dropout, dropout_multiplier, init_weights

__all__ = ["TemporalEncoder", "TemporalEncoderLayer", "dropout_attention"]


def dropout_attention(q: Tensor, k: Tensor, v: Tensor, p: float, causal: bool) -> Tensor:
    """Scaled dot-product attention with dropout ``p`` on the weights: ``[N, H, Sq, dh]``.

    ``q [N, H, Sq, dh]``, ``k`` / ``v [N, H, S, dh]``; ``causal`` masks key ``j > i``
    (``Sq == S``). ``Sq = 1`` with ``causal=False`` is the last query over all keys.
    """
    sq, dh, s = q.shape[2], q.shape[3], k.shape[2]
    scores = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(dh))  # [N, H, Sq, S]
    if causal:
        future = torch.ones(sq, s, dtype=torch.bool, device=q.device).triu(1)
        scores = scores.masked_fill(future, float("-inf"))
    weights = scores.softmax(dim=-1)
    if p > 0.0:
        weights = weights * dropout_multiplier(weights, p)
    return torch.matmul(weights, v)


class TemporalEncoderLayer(nn.Module):
    """Pre-norm transformer layer (official parameter names)."""

    def __init__(self, embed_dim: int, num_heads: int = 8, dropout: float = 0.1) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.self_attn = nn.MultiheadAttention(embed_dim, num_heads, dropout=dropout)
        self.linear1 = nn.Linear(embed_dim, embed_dim * 4)
        self.dropout = Dropout(dropout)
        self.linear2 = nn.Linear(embed_dim * 4, embed_dim)
        self.norm1 = nn.LayerNorm(embed_dim)
        self.norm2 = nn.LayerNorm(embed_dim)
        self.dropout1 = Dropout(dropout)
        self.dropout2 = Dropout(dropout)

    def forward(self, x: Tensor, cls_only: bool = False) -> Tensor:
        """``x [N, S, D]`` -> ``[N, S, D]`` (causal), or ``[N, 1, D]`` for the last position."""
        n, s, d = x.shape
        h, dh = self.num_heads, d // self.num_heads
        qkv = F.linear(self.norm1(x), self.self_attn.in_proj_weight, self.self_attn.in_proj_bias)
        q, k, v = qkv.view(n, s, 3, h, dh).permute(2, 0, 3, 1, 4).unbind(0)  # [N, H, S, dh]
        p = self.self_attn.dropout if self.training else 0.0
        residual = x[:, -1:] if cls_only else x
        if cls_only:
            q = q[:, :, -1:]
        if p > 0.0:
            att = dropout_attention(q, k, v, p, causal=not cls_only)
        else:
            att = F.scaled_dot_product_attention(q, k, v, is_causal=not cls_only)
        att = att.transpose(1, 2).reshape(n, -1, d)
        out = self.self_attn.out_proj
        x = residual + self.dropout1(F.linear(att, out.weight, out.bias))
        hidden = self.linear2(self.dropout(F.relu(self.linear1(self.norm2(x)))))
        return x + self.dropout2(hidden)


class _Stack(nn.Module):
    """Container named like ``nn.TransformerEncoder`` (``layers``, ``norm``)."""

    def __init__(self, layers: list[TemporalEncoderLayer], embed_dim: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(layers)
        self.norm = nn.LayerNorm(embed_dim)


class TemporalEncoder(nn.Module):
    """Causal transformer over ``T`` per-step agent embeddings and a trailing CLS token.

    Args:
        historical_steps: ``T`` observed steps.
        embed_dim: Feature size ``D``.
        num_heads: Attention heads.
        num_layers: Transformer layers.
        dropout: Dropout rate.
    """

    def __init__(
        self,
        historical_steps: int,
        embed_dim: int,
        num_heads: int = 8,
        num_layers: int = 4,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        layers = [TemporalEncoderLayer(embed_dim, num_heads, dropout) for _ in range(num_layers)]
        self.transformer_encoder = _Stack(layers, embed_dim)
        self.padding_token = nn.Parameter(torch.empty(historical_steps, 1, embed_dim))
        self.cls_token = nn.Parameter(torch.empty(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.empty(historical_steps + 1, 1, embed_dim))
        for token in (self.padding_token, self.cls_token, self.pos_embed):
            nn.init.normal_(token, mean=0.0, std=0.02)
        self.apply(init_weights)

    def forward(self, x: Tensor, padding_mask: Tensor) -> Tensor:
        """Per-step embeddings ``x [T, N, D]``, ``padding_mask [N, T]`` -> CLS output ``[N, D]``."""
        x = torch.where(padding_mask.t().unsqueeze(-1), self.padding_token, x)
        x = torch.cat((x, self.cls_token.expand(-1, x.shape[1], -1)), dim=0) + self.pos_embed
        x = x.transpose(0, 1)  # [N, T+1, D]
        layers = self.transformer_encoder.layers
        for i, layer in enumerate(layers):
            x = layer(x, cls_only=i == len(layers) - 1)
        return self.transformer_encoder.norm(x[:, -1])
