"""HiVT's gated graph attention as a :class:`~torch_geometric.nn.MessagePassing` layer.

:class:`GatedAttention` is the attention of HiVT's agent-agent, agent-lane and global
interaction layers. With ``q_i [H, D/H]`` the query of target ``i`` and ``k_e``, ``v_e``
``[H, D/H]`` the key and value of its incoming edge ``e`` (HiVT's keys and values are
per edge: they embed the edge in the target's frame), per head::

    alpha_e = softmax_{e -> i}(q_i . k_e / sqrt(D/H))
    m_i = sum_{e -> i} alpha_e v_e

:meth:`GatedAttention.message` computes the scores and the weights
(:func:`torch_geometric.utils.softmax`) and returns the weighted values ``[E, H, D/H]``;
:meth:`~torch_geometric.nn.MessagePassing.propagate` gathers the queries and sums the
messages into the targets (``aggr="add"``). A pre-norm residual block wraps the
aggregate ``m``::

    h = x + proj_drop(out_proj(m + sigmoid(W_ih m + W_hh c) * (W_self c - m)))
    out = h + mlp(norm2(h))

with ``c = norm1(x)`` the normalised target feature (HiVT's gated update). Parameter
names (``lin_self``, ``lin_ih``, ``lin_hh``, ``out_proj``, ``norm1``, ``norm2``,
``mlp``) are those of the official HiVT modules.

An edge set of more than :attr:`GatedAttention.edge_chunk` edges is split by target
(:func:`target_parts`): consecutive ranges of targets with about that many incoming
edges each, every range one :meth:`propagate` over its own edges. A target's edges stay
in one part, so each part's softmax and sum are exact and the parts only bound the size
of the per-edge intermediates (keys, values, gathered queries, scores). Edge sets with
hundreds of edges per target can instead run the blocked kernel of
:mod:`fokd_pyg.nn.hivt.blocked_attention` (:meth:`GatedAttention.blocked_attention_block`),
the same function; both give the aggregate ``m`` to the same gated update.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeAlias

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import softmax

from fokd_pyg.nn.hivt.blocked_attention import EmbedFn, blocked_attention
from fokd_pyg.nn.layers import Dropout, fused_linear
from fokd_pyg.nn.target_blocks import TargetBlocks

__all__ = ["GatedAttention", "KeyValueFn", "target_parts"]

#: ``fn(edges) -> (key, value)``: keys and values ``[e, H, D/H]`` of the edges ``edges``
#: (a slice of the edge set or ``[e]`` edge indices; contiguous tensors, as the per-edge
#: products are slow on strided views).
KeyValueFn: TypeAlias = Callable[[slice | Tensor], tuple[Tensor, Tensor]]


def target_parts(
    target: Tensor, num_targets: int, max_edges: int
) -> tuple[list[slice | Tensor], list[int]]:
    """Split the edges into parts that each hold all the edges of a range of targets.

    Args:
        target: ``[E]`` target node of every edge.
        num_targets: ``N_dst``, the targets ``0 .. N_dst - 1``.
        max_edges: Edges per part: a new part starts at the target holding edge
            ``k * max_edges`` in target order, so a part holds about as many (more when
            a target's edges cross the boundary, and all edges of a target, however many).

    Returns:
        The edges of each part (slices of the edge set when it is sorted by target, else
        ``[e]`` edge indices in target order) and the number of consecutive targets in
        each part (summing to ``N_dst``; targets without edges included).
    """
    num_edges = target.numel()
    if num_edges <= max_edges:
        return [slice(0, num_edges)], [num_targets]
    order = None
    if not bool((target[1:] >= target[:-1]).all()):
        order = torch.argsort(target, stable=True)
        target = target.index_select(0, order)
    degree = torch.bincount(target, minlength=num_targets)
    ptr = torch.cat((degree.new_zeros(1), degree.cumsum(0)))  # target t: edges ptr[t] .. ptr[t + 1]
    starts = torch.arange(0, num_edges, max_edges, device=target.device)
    first = torch.searchsorted(ptr, starts, right=True) - 1  # the target holding each start
    first[0] = 0  # targets before the first edge join the first part
    bounds = torch.cat((torch.unique_consecutive(first), first.new_full((1,), num_targets)))
    target_bounds, edge_bounds = bounds.tolist(), ptr[bounds].tolist()
    counts = [b - a for a, b in zip(target_bounds[:-1], target_bounds[1:], strict=True)]
    spans = zip(edge_bounds[:-1], edge_bounds[1:], strict=True)
    if order is None:
        return [slice(a, b) for a, b in spans], counts
    return [order[a:b] for a, b in spans], counts


class GatedAttention(MessagePassing):
    """Multi-head attention of target nodes over their incoming edges, HiVT style.

    Subclasses build queries ``[N_dst, H, D/H]`` and a :data:`KeyValueFn`, call
    :meth:`attention_block` (or :meth:`blocked_attention_block`), then
    :meth:`feed_forward`.

    Args:
        embed_dim: Feature size ``D`` (divisible by ``num_heads``).
        num_heads: Attention heads ``H``.
        dropout: Dropout on attention weights, the projected block output and the MLP.
    """

    #: Edges per :meth:`propagate` (see :func:`target_parts`); the blocked kernel's
    #: slots per part of blocks.
    edge_chunk: int = 8192

    def __init__(self, embed_dim: int, num_heads: int = 8, dropout: float = 0.1) -> None:
        super().__init__(aggr="add", node_dim=0)
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim {embed_dim} is not divisible by num_heads {num_heads}")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
        self.scale = 1.0 / math.sqrt(self.head_dim)
        self.lin_self = nn.Linear(embed_dim, embed_dim)
        self.attn_drop = Dropout(dropout)
        self.lin_ih = nn.Linear(embed_dim, embed_dim)
        self.lin_hh = nn.Linear(embed_dim, embed_dim)
        self.out_proj = nn.Linear(embed_dim, embed_dim)
        self.proj_drop = Dropout(dropout)
        self.norm1 = nn.LayerNorm(embed_dim)
        self.norm2 = nn.LayerNorm(embed_dim)
        self.mlp = nn.Sequential(
            nn.Linear(embed_dim, embed_dim * 4),
            nn.ReLU(inplace=True),
            Dropout(dropout),
            nn.Linear(embed_dim * 4, embed_dim),
            Dropout(dropout),
        )

    def heads(self, x: Tensor) -> Tensor:
        """``[M, D]`` -> ``[M, H, D/H]`` (a view)."""
        return x.view(-1, self.num_heads, self.head_dim)

    def attention_block(
        self,
        query: Tensor,
        key_value: KeyValueFn,
        center: Tensor,
        edge_index: Tensor,
        num_src: int,
        tap_mask: Tensor | None = None,
    ) -> Tensor:
        """Attention, gated update and output projection: ``[N_dst, D]``.

        Args:
            query: ``[N_dst, H, D/H]`` target queries.
            key_value: Keys and values of a part of the edges (:data:`KeyValueFn`).
            center: ``[N_dst, D]`` normalised target features (the gate's input).
            edge_index: ``[2, E]`` (source, target) pairs.
            num_src: Number of source nodes.
            tap_mask: ``[N_dst]`` bool rows of the aggregate that count, handed to
                :meth:`aggregated`.
        """
        parts, counts = target_parts(edge_index[1], center.shape[0], self.edge_chunk)
        if len(parts) == 1:
            key, value = key_value(parts[0])
            aggregate = self.propagate(
                edge_index, query=query, key=key, value=value, size=(num_src, counts[0])
            )
            return self.gated_output(aggregate, center, tap_mask)
        aggregates, first = [], 0
        for edges, count, part_query in zip(parts, counts, query.split(counts), strict=True):
            key, value = key_value(edges)
            part_index = edge_index[:, edges] - edge_index.new_tensor([[0], [first]])
            aggregates.append(
                self.propagate(
                    part_index, query=part_query, key=key, value=value, size=(num_src, count)
                )
            )
            first += count
        return self.gated_output(torch.cat(aggregates), center, tap_mask)

    def blocked_attention_block(
        self,
        query: Tensor,
        embed: EmbedFn,
        key_proj: nn.Linear,
        value_proj: nn.Linear,
        center: Tensor,
        blocks: TargetBlocks,
        tap_mask: Tensor | None = None,
    ) -> Tensor:
        """:meth:`attention_block` with ``key = key_proj(n)``, ``value = value_proj(n)`` of
        edge embeddings ``n``, by the blocked kernel
        (:func:`~fokd_pyg.nn.hivt.blocked_attention.blocked_attention`): ``[N_dst, D]``.

        Args:
            query: ``[N_dst, H, D/H]`` target queries.
            embed: Edge embeddings of a slice of slots (:data:`EmbedFn`).
            key_proj: The ``D -> D`` key projection (with bias, as in HiVT).
            value_proj: The ``D -> D`` value projection (with bias).
            center: ``[N_dst, D]`` normalised target features (the gate's input).
            blocks: The edges grouped by target (:class:`TargetBlocks`).
            tap_mask: ``[N_dst]`` bool rows of the aggregate that count.
        """
        aggregate = blocked_attention(
            query,
            embed,
            key_proj,
            value_proj,
            blocks,
            center.shape[0],
            self.attn_drop,
            self.edge_chunk,
        )
        return self.gated_output(aggregate, center, tap_mask)

    def message(
        self,
        query_i: Tensor,
        key: Tensor,
        value: Tensor,
        index: Tensor,
        ptr: Tensor | None,
        size_i: int | None,
    ) -> Tensor:
        """Attention-weighted values ``[E, H, D/H]``.

        Args:
            query_i: ``[E, H, D/H]`` query of each edge's target.
            key: ``[E, H, D/H]`` edge keys.
            value: ``[E, H, D/H]`` edge values.
            index: ``[E]`` target of each edge (the softmax groups).
            ptr: CSR offsets of the targets, or None.
            size_i: Number of targets.
        """
        score = (query_i * key).sum(dim=-1) * self.scale  # [E, H]
        alpha = self.attn_drop(softmax(score, index, ptr, size_i))
        return value * alpha.unsqueeze(-1)

    def gated_output(self, aggregate: Tensor, center: Tensor, tap_mask: Tensor | None) -> Tensor:
        """HiVT's gated update of the aggregate ``[N_dst, H, D/H]`` with ``center [N_dst, D]``,
        then the output projection: ``[N_dst, D]``."""
        inputs = self.aggregated(aggregate.reshape(-1, self.embed_dim), tap_mask)
        hidden, self_proj = fused_linear(center, self.lin_hh, self.lin_self).chunk(2, dim=-1)
        gate = torch.sigmoid(self.lin_ih(inputs) + hidden)
        return self.proj_drop(self.out_proj(inputs + gate * (self_proj - inputs)))

    def aggregated(self, inputs: Tensor, tap_mask: Tensor | None) -> Tensor:
        """Hook on the aggregated message ``[N_dst, D]`` before the update (identity)."""
        return inputs

    def feed_forward(self, x: Tensor) -> Tensor:
        """Residual MLP block ``x + mlp(norm2(x))``, ``[M, D]``."""
        return x + self.mlp(self.norm2(x))
