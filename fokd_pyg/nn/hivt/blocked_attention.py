"""Blocked attention of targets over many incoming edges: HiVT's agent-map kernel.

The function of :meth:`~fokd_pyg.nn.hivt.gated_attention.GatedAttention.message` summed
per target (``softmax_e(q_i . k_e / sqrt(D/H))``-weighted values, per head), for edge
sets with hundreds of edges per target (agent-lane), with ``k_e = W_k n_e + b_k`` and
``v_e = W_v n_e + b_v`` projections of an edge embedding ``n_e [D]``.

The edges are laid out in :class:`~fokd_pyg.nn.target_blocks.TargetBlocks` (blocks of
``B`` slots of one target each), and the key and value projections are reassociated onto
the targets, where they are cheap. Per head ``h``, with ``q_ih [D/H]`` the scaled query
and ``W_kh [D/H, D]`` the head's rows of ``W_k``::

    score_eh = q_ih . (W_kh n_e + b_kh) = (W_kh^T q_ih) . n_e + q_ih . b_kh
    sum_e alpha_eh (W_vh n_e + b_vh) = W_vh (sum_e alpha_eh n_e) + b_vh sum_e alpha_eh

The scores are ``[b, B, D] x [b, D, H]`` batched products and the weighted sums
``[b, H, B] x [b, B, D]`` ones, so no per-edge key, value or gathered query is formed;
the softmax is reduced per block (:func:`~fokd_pyg.nn.target_blocks.block_softmax`).
The key bias term ``q_ih . b_kh`` is the same for every edge of a target and head and
the softmax removes it; it is kept so that the scores are those of the per-edge path.

The blocks are processed in parts of at most ``max_slots`` slots, so that an edge
embedding part ``[b, B, D]`` is used while it is in cache; only the scores ``[S, H]`` of
all slots are held at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeAlias

import torch
from torch import Tensor, nn

from fokd_pyg.nn.target_blocks import TargetBlocks, block_softmax, block_sum

__all__ = ["EmbedFn", "block_weights", "blocked_attention"]

#: ``fn(slots) -> embedding``: the ``[s, D]`` edge embeddings (the input of the key and
#: value projections) of the edges in the slots ``slots`` of a :class:`TargetBlocks`
#: (the caller maps slots to edges with ``blocks.edge[slots]``).
EmbedFn: TypeAlias = Callable[[slice], Tensor]


def blocked_attention(
    query: Tensor,
    embed: EmbedFn,
    key_proj: nn.Linear,
    value_proj: nn.Linear,
    blocks: TargetBlocks,
    num_targets: int,
    dropout: nn.Module,
    max_slots: int,
) -> Tensor:
    """Attention-weighted sum of the values of each target's edges: ``[N_dst, H, D/H]``.

    Args:
        query: ``[N_dst, H, D/H]`` target queries (unscaled).
        embed: Edge embeddings ``[s, D]`` of a slice of slots (:data:`EmbedFn`).
        key_proj: The ``D -> D`` key projection (with bias, as in HiVT).
        value_proj: The ``D -> D`` value projection (with bias).
        blocks: The edges grouped by target (:class:`TargetBlocks`).
        num_targets: ``N_dst``; targets without edges get zeros.
        dropout: Dropout on the attention weights ``[S, H]``.
        max_slots: Slots per part of blocks evaluated at once.
    """
    if key_proj.bias is None or value_proj.bias is None:
        raise ValueError("blocked attention expects key and value projections with biases")
    heads, head_dim = query.shape[1], query.shape[2]
    dim = heads * head_dim
    query = query * (1.0 / math.sqrt(head_dim))
    # score = n . (W_k^T q) + q . b_k per head: [N_dst, H, D] and [N_dst, H, 1]
    key_query = torch.einsum("nhd,hdk->nhk", query, key_proj.weight.view(heads, head_dim, dim))
    key_bias = (query * key_proj.bias.view(heads, head_dim)).sum(-1, keepdim=True)
    parts = blocks.parts(max_slots)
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
    alpha = block_weights(score, blocks, num_targets, dropout)
    return _weighted_values(alpha, embeds, parts, blocks, value_proj, num_targets)


def block_weights(
    score: Tensor, blocks: TargetBlocks, num_targets: int, dropout: nn.Module
) -> Tensor:
    """Attention weights ``[S, H]`` of the slot scores ``score [S, H]``: softmax over each
    target's slots, then ``dropout``; padding slots get weight 0."""
    score = score.masked_fill(~blocks.valid.unsqueeze(-1), float("-inf"))
    return dropout(block_softmax(score, blocks, num_targets))


def _weighted_values(
    alpha: Tensor,
    embeds: list[Tensor],
    parts: list[slice],
    blocks: TargetBlocks,
    value_proj: nn.Linear,
    num_targets: int,
) -> Tensor:
    """``W_v (sum_e alpha_e n_e) + b_v sum_e alpha_e`` per target and head, from the
    weights ``alpha [S, H]`` and the embedding parts ``embeds`` (``[b, B, D]`` each):
    ``[N_dst, H, D/H]``."""
    heads, dim = alpha.shape[1], value_proj.in_features
    head_dim = value_proj.out_features // heads
    weighted = alpha.new_zeros(num_targets, heads * dim)  # sum_e alpha_eh n_e: [N_dst, H * D]
    alphas = alpha.split([blocks.size * (part.stop - part.start) for part in parts])
    for part, part_alpha, emb in zip(parts, alphas, embeds, strict=True):
        block_alpha = part_alpha.view(-1, blocks.size, heads).transpose(1, 2)  # [b, H, B]
        summed = torch.bmm(block_alpha, emb).view(-1, heads * dim)
        weighted = weighted.index_add(0, blocks.target[part], summed)
    alpha_sum = block_sum(alpha, blocks, num_targets)  # [N_dst, H]
    weight = value_proj.weight.view(heads, head_dim, dim)
    out = torch.einsum("nhk,hdk->nhd", weighted.view(num_targets, heads, dim), weight)
    return out + value_proj.bias.view(heads, head_dim) * alpha_sum.unsqueeze(-1)
