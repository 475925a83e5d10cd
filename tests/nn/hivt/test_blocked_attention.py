"""Tests for fokd_pyg/nn/hivt/blocked_attention.py: the blocked agent-map kernel against
a per-target loop, its weights on padding slots, its bias requirement."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor, nn

from fokd_pyg.nn.hivt.blocked_attention import block_weights, blocked_attention
from fokd_pyg.nn.layers import Dropout
from fokd_pyg.nn.target_blocks import target_blocks


def _edges() -> Tensor:
    # 4 targets; target 3 has no incoming edge, target 0 has three.
    return torch.tensor([[0, 1, 4, 2, 3, 0, 4], [0, 0, 0, 1, 1, 2, 2]])


def _reference(
    query: Tensor, emb: Tensor, key: nn.Linear, value: nn.Linear, target: Tensor, num: int
) -> Tensor:
    """Per target: softmax(q . k / sqrt(D/H)) over its edges, weighted values summed."""
    heads, head_dim = query.shape[1:]
    out = query.new_zeros(num, heads, head_dim)
    for i in range(num):
        incoming = (target == i).nonzero().flatten()
        if incoming.numel():
            k = key(emb[incoming]).view(-1, heads, head_dim)
            v = value(emb[incoming]).view(-1, heads, head_dim)
            alpha = ((k * query[i]).sum(-1) / math.sqrt(head_dim)).softmax(0)  # [e, H]
            out[i] = (alpha.unsqueeze(-1) * v).sum(0)
    return out


@pytest.mark.parametrize(("block_size", "max_slots"), [(1, 8192), (2, 2), (3, 8192), (8, 4)])
def test_blocked_attention_matches_a_per_target_loop(block_size: int, max_slots: int) -> None:
    torch.manual_seed(0)
    edge_index = _edges()
    key, value = nn.Linear(16, 16).double(), nn.Linear(16, 16).double()
    nn.init.normal_(key.bias)
    nn.init.normal_(value.bias)
    query = torch.randn(4, 4, 4, dtype=torch.float64)
    emb = torch.randn(edge_index.shape[1], 16, dtype=torch.float64)
    blocks = target_blocks(edge_index, 4, block_size)
    out = blocked_attention(
        query,
        lambda slots: emb[blocks.edge[slots]],
        key,
        value,
        blocks,
        4,
        nn.Identity(),
        max_slots,
    )
    expected = _reference(query, emb, key, value, edge_index[1], 4)
    assert out.shape == (4, 4, 4)
    assert torch.allclose(out, expected, atol=1e-12)
    assert torch.equal(out[3], torch.zeros(4, 4, dtype=torch.float64))  # no edges: no message


def test_blocked_weights_are_zero_on_padding_slots_with_dropout() -> None:
    dropout = Dropout(0.5).train()
    blocks = target_blocks(_edges(), 4, 2)  # degrees 3, 2, 2, 0 -> one padding slot
    score = torch.randn(blocks.edge.numel(), 4).masked_fill(
        ~blocks.valid.unsqueeze(-1), float("-inf")
    )
    torch.manual_seed(0)
    alpha = block_weights(score, blocks, 4, dropout)
    assert int((~blocks.valid).sum()) == 1
    assert torch.isfinite(alpha).all() and torch.all(alpha[~blocks.valid] == 0)
    assert set(alpha[blocks.valid].flatten().tolist()) - {0.0}  # dropout keeps some


def test_blocked_attention_needs_biased_projections() -> None:
    blocks = target_blocks(_edges(), 4, 2)
    emb = torch.randn(7, 16)
    with pytest.raises(ValueError, match="with biases"):
        blocked_attention(
            torch.randn(4, 4, 4),
            lambda slots: emb[blocks.edge[slots]],
            nn.Linear(16, 16, bias=False),
            nn.Linear(16, 16),
            blocks,
            4,
            nn.Identity(),
            8192,
        )
