"""HiVT-style gated graph attention as a :class:`~torch_geometric.nn.MessagePassing` layer.

:class:`GatedAttention` is the attention pattern of HiVT's agent-agent, agent-lane and
global-interaction layers written once as a :class:`~torch_geometric.nn.MessagePassing`
layer whose per-edge work is a handful of whole-edge-set tensor ops, no Python work per
edge:

* queries are projected per *target node* (not per edge) and gathered;
* the subclass supplies a function computing the keys and values of a slice of the
  edges (contiguous ``[e, H, D/H]`` each); the layer evaluates it over the edge
  set in chunks of :attr:`GatedAttention.edge_chunk` edges and keeps only the
  query-key scores ``[E, H]`` and the value chunks;
* :meth:`GatedAttention.message` normalises the scores with
  :func:`torch_geometric.utils.softmax` over each target's incoming edges (the
  attention weights are the messages);
* :meth:`GatedAttention.aggregate` sums ``alpha * value`` into the targets by scatter
  (``index_add``), chunk by chunk;
* :meth:`GatedAttention.update` is HiVT's gated update.

:meth:`GatedAttention.blocked_attention_block` is the same attention for edge sets with
many edges per target (agent-lane: some 300), laid out in
:class:`~fokd_pyg.nn.target_blocks.TargetBlocks`. The key and value projections are
reassociated onto the targets, where they are cheap: with ``n_e`` the edge embedding,
``q_i . (W_k n_e + b_k) = (W_k^T q_i) . n_e + q_i . b_k`` per head, and
``sum_e alpha_e (W_v n_e + b_v) = W_v (sum_e alpha_e n_e) + b_v sum_e alpha_e``. The
scores and the weighted sums are batched matrix products over blocks of one target's
edges, so no per-edge key, value, gathered query or key-query product is formed (only
the ``[E, H]`` scores): two of the five ``[E, D] x [D, D]`` products of every edge and
five per-edge elementwise passes go. The key bias term ``q . b_k`` is the same for every
edge of a target and head, so the softmax removes it (in both paths); it is kept so that
the scores are those of the per-edge path.

The chunking does not change the mathematics; it keeps the intermediates of a chunk in
cache and in the allocator's reused heap instead of freshly mapped (page-faulting)
memory, and no ``[E, D]`` key, query or weighted-value tensor is ever materialised in
full, which makes these memory-bound stages severalfold cheaper on the CPU for batches
of hundreds of thousands of edges.

A pre-norm residual block wraps the attention::

    h = x + proj_drop(out_proj(gated_update(sum_j alpha_ij v_ij, norm1(x))))
    out = h + mlp(norm2(h))

with HiVT's gated update ``m + sigmoid(W_ih m + W_hh c) * (W_self c - m)`` where ``m``
is the aggregated message and ``c`` the normalised target feature. Parameter names
(``lin_self``, ``lin_ih``, ``lin_hh``, ``out_proj``, ``norm1``, ``norm2``, ``mlp``) are
those of the official HiVT modules.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeAlias

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import softmax

from fokd_pyg.nn.layers import Dropout, fused_linear
from fokd_pyg.nn.target_blocks import TargetBlocks, block_softmax, block_sum

__all__ = ["EmbedFn", "GatedAttention", "KeyValueFn"]


#: ``fn(slots) -> embedding``: the ``[s, D]`` edge embeddings (the input of the key and
#: value projections) of the edges in the slots ``slots`` of a :class:`TargetBlocks`
#: (the caller maps slots to edges with ``blocks.edge[slots]``).
EmbedFn: TypeAlias = Callable[[slice], Tensor]

#: ``fn(part) -> (key, value)``: keys and values ``[e, H, D/H]`` of the edges ``part``
#: (contiguous tensors: strided views make the per-edge products several times slower).
KeyValueFn: TypeAlias = Callable[[slice], tuple[Tensor, Tensor]]


class GatedAttention(MessagePassing):
    """Multi-head attention of target nodes over their incoming edges, HiVT style.

    Subclasses build queries ``[N_dst, H, D/H]`` and a :data:`KeyValueFn`, call
    :meth:`attention_block`, then :meth:`feed_forward`.

    Args:
        embed_dim: Feature size ``D`` (divisible by ``num_heads``).
        num_heads: Attention heads ``H``.
        dropout: Dropout on attention weights, the projected block output and the MLP.
    """

    #: Edges per chunk of the per-edge pipelines (see the module docstring).
    edge_chunk: int = 8192

    def __init__(self, embed_dim: int, num_heads: int = 8, dropout: float = 0.1) -> None:
        super().__init__(aggr="add", node_dim=0)
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim {embed_dim} is not divisible by num_heads {num_heads}")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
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

    def edge_parts(self, num_edges: int) -> list[slice]:
        """Consecutive slices of at most :attr:`edge_chunk` edges covering ``num_edges``."""
        step = self.edge_chunk
        if num_edges <= step:
            return [slice(0, num_edges)]
        return [slice(i, min(i + step, num_edges)) for i in range(0, num_edges, step)]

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
            key_value: Keys and values of a slice of the edges (:data:`KeyValueFn`).
            center: ``[N_dst, D]`` normalised target features (the gate's input).
            edge_index: ``[2, E]`` (source, target) pairs.
            num_src: Number of source nodes.
            tap_mask: ``[N_dst]`` bool rows of the aggregate that count, handed to
                :meth:`aggregated`.
        """
        target = edge_index[1]
        parts = self.edge_parts(target.numel())
        query_rows = query.reshape(query.shape[0], self.embed_dim)  # row gathers are memcpy
        scores, values = [], []
        for part in parts:
            key, value = key_value(part)
            query_part = query_rows.index_select(0, target[part]).view_as(key)
            scores.append((query_part * key).sum(dim=-1))
            values.append(value)
        score = scores[0] if len(scores) == 1 else torch.cat(scores)
        score = score * (1.0 / math.sqrt(self.head_dim))
        return self._attend(edge_index, score, values, parts, None, None, center, tap_mask, num_src)

    def blocked_attention_block(
        self,
        query: Tensor,
        embed: EmbedFn,
        key_proj: nn.Linear,
        value_proj: nn.Linear,
        center: Tensor,
        blocks: TargetBlocks,
        num_src: int,
        tap_mask: Tensor | None = None,
    ) -> Tensor:
        """:meth:`attention_block` with ``key = key_proj(n)``, ``value = value_proj(n)`` of
        edge embeddings ``n``, reassociated onto the targets (module docstring): ``[N_dst, D]``.

        Args:
            query: ``[N_dst, H, D/H]`` target queries.
            embed: Edge embeddings of a slice of slots (:data:`EmbedFn`).
            key_proj: The ``D -> D`` key projection (with bias, as in HiVT).
            value_proj: The ``D -> D`` value projection (with bias).
            center: ``[N_dst, D]`` normalised target features (the gate's input).
            blocks: The edges grouped by target (:class:`TargetBlocks`).
            num_src: Number of source nodes.
            tap_mask: ``[N_dst]`` bool rows of the aggregate that count.
        """
        heads, head_dim, dim = self.num_heads, self.head_dim, self.embed_dim
        if key_proj.bias is None or value_proj.bias is None:
            raise ValueError("blocked attention expects key and value projections with biases")
        query = query * (1.0 / math.sqrt(head_dim))
        # score = n . (W_k^T q) + q . b_k per head: [N_dst, H, D] and [N_dst, H]
        key_query = torch.einsum("nhd,hdk->nhk", query, key_proj.weight.view(heads, head_dim, dim))
        key_bias = (query * key_proj.bias.view(heads, head_dim)).sum(-1, keepdim=True)
        parts = blocks.parts(self.edge_chunk)
        scores, embeds = [], []
        for part in parts:
            emb = embed(blocks.slots(part)).view(-1, blocks.size, dim)  # [b, B, D]
            target = blocks.target[part]
            score = torch.baddbmm(
                key_bias.index_select(0, target).transpose(1, 2),  # [b, 1, H]
                emb,
                key_query.index_select(0, target).transpose(1, 2),  # [b, D, H]
            )
            scores.append(score.view(-1, heads))
            embeds.append(emb)
        score = scores[0] if len(scores) == 1 else torch.cat(scores)
        score = score.masked_fill(~blocks.valid.unsqueeze(-1), float("-inf"))
        return self._attend(
            blocks.edge_index, score, embeds, parts, blocks, value_proj, center, tap_mask, num_src
        )

    def _attend(
        self,
        edge_index: Tensor,
        score: Tensor,
        values: list[Tensor],
        parts: list[slice],
        blocks: TargetBlocks | None,
        value_proj: nn.Linear | None,
        center: Tensor,
        tap_mask: Tensor | None,
        num_src: int,
    ) -> Tensor:
        """Softmax, aggregation and gated update by :meth:`propagate`, then the output
        projection: ``[N_dst, D]`` (``blocks`` None: per edge)."""
        out = self.propagate(
            edge_index,
            score=score,
            values=values,
            parts=parts,
            blocks=blocks,
            value_proj=value_proj,
            center=center,
            tap_mask=tap_mask,
            size=(num_src, center.shape[0]),
        )
        return self.proj_drop(self.out_proj(out))

    def message(
        self,
        score: Tensor,
        index: Tensor,
        ptr: Tensor | None,
        size_i: int | None,
        blocks: TargetBlocks | None,
    ) -> Tensor:
        """Attention weights ``[E, H]``: softmax of the scaled scores over each target
        (over each target's slots, with ``blocks``)."""
        if blocks is None:
            return self.attn_drop(softmax(score, index, ptr, size_i))
        num = int(size_i) if size_i is not None else int(index.max()) + 1
        return self.attn_drop(block_softmax(score, blocks, num))

    def aggregate(
        self,
        inputs: Tensor,
        index: Tensor,
        values: list[Tensor],
        parts: list[slice],
        blocks: TargetBlocks | None,
        value_proj: nn.Linear | None,
        dim_size: int | None = None,
    ) -> Tensor:
        """``sum_e alpha_e * value_e`` into each target by scatter: ``[N_dst, H, D/H]``.

        With ``blocks``, ``values`` are the edge embeddings ``[b, B, D]`` of the block
        parts ``parts`` and ``value_proj`` is applied to their weighted sums.
        """
        size = int(dim_size) if dim_size is not None else int(index.max()) + 1
        if blocks is not None:
            if value_proj is None:
                raise ValueError("blocked aggregation needs the value projection")
            return self._aggregate_blocks(inputs, index, values, parts, size, blocks, value_proj)
        out = inputs.new_zeros(size, self.embed_dim)  # rows: index_add / its backward copy rows
        alphas = inputs.split([part.stop - part.start for part in parts])
        for part, alpha, value in zip(parts, alphas, values, strict=True):
            weighted = (value * alpha.unsqueeze(-1)).view(-1, self.embed_dim)
            out = out.index_add(0, index[part], weighted)
        return out.view(size, self.num_heads, self.head_dim)

    def _aggregate_blocks(
        self,
        alpha: Tensor,
        index: Tensor,
        embeds: list[Tensor],
        parts: list[slice],
        size: int,
        blocks: TargetBlocks,
        value_proj: nn.Linear,
    ) -> Tensor:
        """``W_v (sum_e alpha_e n_e) + b_v sum_e alpha_e`` per target and head."""
        heads, head_dim, dim = self.num_heads, self.head_dim, self.embed_dim
        weighted = alpha.new_zeros(size, heads * dim)  # sum_e alpha_eh n_e: [N_dst, H * D]
        alphas = alpha.split([blocks.size * (part.stop - part.start) for part in parts])
        for part, part_alpha, emb in zip(parts, alphas, embeds, strict=True):
            block_alpha = part_alpha.view(-1, blocks.size, heads).transpose(1, 2)  # [b, H, B]
            summed = torch.bmm(block_alpha, emb).view(-1, heads * dim)
            weighted = weighted.index_add(0, blocks.target[part], summed)
        alpha_sum = block_sum(alpha, blocks, size)  # [N_dst, H]
        weight = value_proj.weight.view(heads, head_dim, dim)
        out = torch.einsum("nhk,hdk->nhd", weighted.view(size, heads, dim), weight)
        return out + value_proj.bias.view(heads, head_dim) * alpha_sum.unsqueeze(-1)

    def aggregated(self, inputs: Tensor, tap_mask: Tensor | None) -> Tensor:
        """Hook on the aggregated message ``[N_dst, D]`` before the update (identity)."""
        return inputs

    def update(self, inputs: Tensor, center: Tensor, tap_mask: Tensor | None) -> Tensor:
        """HiVT's gated update of the aggregate ``[N_dst, H, D/H]`` with ``center [N_dst, D]``."""
        inputs = self.aggregated(inputs.reshape(-1, self.embed_dim), tap_mask)
        hidden, self_proj = fused_linear(center, self.lin_hh, self.lin_self).chunk(2, dim=-1)
        gate = torch.sigmoid(self.lin_ih(inputs) + hidden)
        return inputs + gate * (self_proj - inputs)

    def feed_forward(self, x: Tensor) -> Tensor:
        """Residual MLP block ``x + mlp(norm2(x))``, ``[M, D]``."""
        return x + self.mlp(self.norm2(x))
