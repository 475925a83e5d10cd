"""Tests for fokd_pyg/nn/gated_attention.py: the attention layer against a dense,
loop-per-target reference, per edge and blocked."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor

from fokd_pyg.nn.gated_attention import GatedAttention
from fokd_pyg.nn.layers import fused_linear
from fokd_pyg.nn.target_blocks import target_blocks


class _Layer(GatedAttention):
    """Minimal subclass: keys and values from the source node features and an edge term."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__(dim, heads, dropout=0.0)
        self.lin_q = torch.nn.Linear(dim, dim)
        self.lin_k = torch.nn.Linear(dim, dim)
        self.lin_v = torch.nn.Linear(dim, dim)

    def forward(
        self,
        x_src: Tensor,
        x_dst: Tensor,
        edge_index: Tensor,
        edge: Tensor,
        block_size: int | None = None,
    ) -> Tensor:
        normed = self.norm1(x_dst)
        if block_size is not None:  # the blocked path, keys and values reassociated
            blocks = target_blocks(edge_index, x_dst.shape[0], block_size)

            def embed(slots: slice) -> Tensor:
                edges = blocks.edge[slots]
                return x_src.index_select(0, edge_index[0, edges]) + edge[edges]

            query = self.heads(self.lin_q(normed))
            update = self.blocked_attention_block(
                query, embed, self.lin_k, self.lin_v, normed, blocks, x_src.shape[0]
            )
            return self.feed_forward(x_dst + update)

        def key_value(part: slice) -> tuple[Tensor, Tensor]:
            per_edge = x_src.index_select(0, edge_index[0, part]) + edge[part]
            kv = fused_linear(per_edge, self.lin_k, self.lin_v).view(-1, 2, *_hd(self))
            return kv[:, 0], kv[:, 1]

        query = self.heads(self.lin_q(normed))
        out = x_dst + self.attention_block(query, key_value, normed, edge_index, x_src.shape[0])
        return self.feed_forward(out)


def _hd(layer: GatedAttention) -> tuple[int, int]:
    return layer.num_heads, layer.head_dim


def _dense(layer: _Layer, x_src: Tensor, x_dst: Tensor, edge_index: Tensor, edge: Tensor) -> Tensor:
    """Straightforward reference: a Python loop over targets, explicit softmax per head."""
    h, dh = _hd(layer)
    normed = layer.norm1(x_dst)
    rows = []
    for i in range(x_dst.shape[0]):
        q = layer.lin_q(normed[i]).view(h, dh)
        incoming = (edge_index[1] == i).nonzero().flatten()
        agg = torch.zeros(h, dh, dtype=x_dst.dtype)
        if incoming.numel():
            feats = x_src[edge_index[0, incoming]] + edge[incoming]
            k = layer.lin_k(feats).view(-1, h, dh)
            v = layer.lin_v(feats).view(-1, h, dh)
            scores = (k * q).sum(-1) / math.sqrt(dh)  # [e, H]
            weights = torch.exp(scores - scores.max(0).values)
            weights = weights / weights.sum(0)
            agg = (weights.unsqueeze(-1) * v).sum(0)
        m = agg.reshape(-1)
        gate = torch.sigmoid(layer.lin_ih(m) + layer.lin_hh(normed[i]))
        rows.append(m + gate * (layer.lin_self(normed[i]) - m))
    updated = torch.stack(rows)
    out = x_dst + layer.out_proj(updated)
    return out + layer.mlp(layer.norm2(out))


def _graph(dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    gen = torch.Generator().manual_seed(0)
    # 5 sources, 4 targets; target 3 has no incoming edge, target 0 has three.
    edge_index = torch.tensor([[0, 1, 4, 2, 3, 0, 4], [0, 0, 0, 1, 1, 2, 2]])
    x_src = torch.randn(5, 16, generator=gen, dtype=dtype)
    x_dst = torch.randn(4, 16, generator=gen, dtype=dtype)
    edge = torch.randn(edge_index.shape[1], 16, generator=gen, dtype=dtype)
    return x_src, x_dst, edge_index, edge


def test_fused_attention_matches_dense_reference() -> None:
    torch.manual_seed(0)
    layer = _Layer(16, 4).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    fused = layer(x_src, x_dst, edge_index, edge)
    dense = _dense(layer, x_src, x_dst, edge_index, edge)
    assert torch.allclose(fused, dense, atol=1e-10)
    # Edge order does not matter.
    perm = torch.tensor([6, 2, 0, 5, 1, 4, 3])
    shuffled = layer(x_src, x_dst, edge_index[:, perm], edge[perm])
    assert torch.allclose(shuffled, fused, atol=1e-10)


def test_chunked_edges_give_the_same_result_and_gradients() -> None:
    torch.manual_seed(2)
    layer = _Layer(16, 4).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    inputs = [t.clone().requires_grad_(True) for t in (x_src, x_dst, edge)]
    whole = layer(*inputs[:2], edge_index, inputs[2])
    grads = torch.autograd.grad(whole.square().sum(), inputs)
    layer.edge_chunk = 3  # 7 edges -> chunks of 3, 3, 1
    assert [(p.start, p.stop) for p in layer.edge_parts(7)] == [(0, 3), (3, 6), (6, 7)]
    chunked = layer(*inputs[:2], edge_index, inputs[2])
    assert torch.allclose(chunked, whole, atol=1e-12)
    for g_whole, g_chunk in zip(grads, torch.autograd.grad(chunked.square().sum(), inputs)):
        assert torch.allclose(g_chunk, g_whole, atol=1e-12)


@pytest.mark.parametrize("block_size", [1, 2, 3, 8])
def test_blocked_attention_matches_dense_reference(block_size: int) -> None:
    torch.manual_seed(3)
    layer = _Layer(16, 4).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    dense = _dense(layer, x_src, x_dst, edge_index, edge)
    blocked = layer(x_src, x_dst, edge_index, edge, block_size=block_size)
    assert torch.allclose(blocked, dense, atol=1e-10)  # target 3, without edges, included
    layer.edge_chunk = 2  # parts of max(1, 2 // B) blocks
    assert torch.allclose(layer(x_src, x_dst, edge_index, edge, block_size), dense, atol=1e-10)


def test_blocked_attention_gradients_match_the_per_edge_path() -> None:
    torch.manual_seed(4)
    layer = _Layer(16, 4).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    inputs = [t.clone().requires_grad_(True) for t in (x_src, x_dst, edge)]
    per_edge = torch.autograd.grad(layer(*inputs[:2], edge_index, inputs[2]).sin().sum(), inputs)
    blocked = layer(*inputs[:2], edge_index, inputs[2], block_size=2).sin().sum()
    for g_edge, g_block in zip(per_edge, torch.autograd.grad(blocked, inputs), strict=True):
        assert torch.allclose(g_block, g_edge, atol=1e-10)
    params = dict(layer.named_parameters())
    g_edge = torch.autograd.grad(layer(x_src, x_dst, edge_index, edge).sin().sum(), params.values())
    out = layer(x_src, x_dst, edge_index, edge, block_size=3).sin().sum()
    for name, a, b in zip(params, g_edge, torch.autograd.grad(out, params.values()), strict=True):
        assert torch.allclose(a, b, atol=1e-10), name


def test_blocked_weights_are_zero_on_padding_slots_with_dropout() -> None:
    layer = GatedAttention(16, 4, dropout=0.5).train()
    _, _, edge_index, _ = _graph(torch.float64)
    blocks = target_blocks(edge_index, 4, 2)  # degrees 3, 2, 2, 0 -> one padding slot
    score = torch.randn(blocks.edge.numel(), 4).masked_fill(
        ~blocks.valid.unsqueeze(-1), float("-inf")
    )
    torch.manual_seed(0)
    alpha = layer.message(score, blocks.edge_index[1], None, 4, blocks)
    assert int((~blocks.valid).sum()) == 1
    assert torch.isfinite(alpha).all() and torch.all(alpha[~blocks.valid] == 0)
    assert set(alpha[blocks.valid].flatten().tolist()) - {0.0}  # dropout keeps some


def test_blocked_attention_needs_biased_projections() -> None:
    layer = _Layer(16, 4).double()
    layer.lin_k = torch.nn.Linear(16, 16, bias=False).double()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    with pytest.raises(ValueError, match="with biases"):
        layer(x_src, x_dst, edge_index, edge, block_size=2)


@pytest.mark.parametrize("block_size", [None, 2])
def test_attention_gradcheck(block_size: int | None) -> None:
    """Per-edge (``None``) and blocked attention against finite differences."""
    torch.manual_seed(1)
    layer = _Layer(8, 2).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    x_src, x_dst, edge = x_src[:, :8], x_dst[:, :8], edge[:, :8]
    inputs = tuple(t.clone().requires_grad_(True) for t in (x_src, x_dst, edge))
    assert torch.autograd.gradcheck(
        lambda a, b, e: layer(a, b, edge_index, e, block_size), inputs, eps=1e-6, atol=1e-5
    )


def test_target_without_edges_gets_only_the_gated_self_term() -> None:
    layer = _Layer(16, 4).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    out = layer(x_src, x_dst, edge_index, edge)
    normed = layer.norm1(x_dst[3])
    gate = torch.sigmoid(layer.lin_ih(torch.zeros(16, dtype=torch.float64)) + layer.lin_hh(normed))
    h = x_dst[3] + layer.out_proj(gate * layer.lin_self(normed))
    assert torch.allclose(out[3], h + layer.mlp(layer.norm2(h)), atol=1e-12)
