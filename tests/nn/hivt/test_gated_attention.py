"""Tests for fokd_pyg/nn/hivt/gated_attention.py: the attention layer against a dense,
loop-per-target reference, per edge and blocked, and its split of the edges by target."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch
from torch import Tensor

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.hivt import HiVT
from fokd_pyg.nn.hivt.gated_attention import GatedAttention, target_parts
from fokd_pyg.nn.layers import fused_linear
from fokd_pyg.nn.target_blocks import target_blocks
from fokd_pyg.scene import Scene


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
                query, embed, self.lin_k, self.lin_v, normed, blocks
            )
            return self.feed_forward(x_dst + update)

        def key_value(part: slice | Tensor) -> tuple[Tensor, Tensor]:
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
    layer.edge_chunk = 3  # 7 edges -> parts of 3, 2, 2 edges: targets 0 | 1 | 2, 3
    parts, counts = target_parts(edge_index[1], 4, 3)
    assert [(p.start, p.stop) for p in parts] == [(0, 3), (3, 5), (5, 7)] and counts == [1, 1, 2]
    chunked = layer(*inputs[:2], edge_index, inputs[2])
    assert torch.allclose(chunked, whole, atol=1e-12)
    for g_whole, g_chunk in zip(grads, torch.autograd.grad(chunked.square().sum(), inputs)):
        assert torch.allclose(g_chunk, g_whole, atol=1e-12)


def test_chunked_shuffled_edges_give_the_same_result_and_gradients() -> None:
    torch.manual_seed(5)
    layer = _Layer(16, 4).double().eval()
    x_src, x_dst, edge_index, edge = _graph(torch.float64)
    perm = torch.tensor([6, 2, 0, 5, 1, 4, 3])
    edge_index, edge = edge_index[:, perm], edge[perm]
    inputs = [t.clone().requires_grad_(True) for t in (x_src, x_dst, edge)]
    whole = layer(*inputs[:2], edge_index, inputs[2])
    grads = torch.autograd.grad(whole.sin().sum(), inputs)
    layer.edge_chunk = 2
    parts, counts = target_parts(edge_index[1], 4, 2)  # edge indices in target order
    assert [p.tolist() for p in parts] == [[1, 2, 4], [5, 6], [0, 3]] and counts == [1, 1, 2]
    chunked = layer(*inputs[:2], edge_index, inputs[2])
    assert torch.allclose(chunked, whole, atol=1e-12)
    for g_whole, g_chunk in zip(grads, torch.autograd.grad(chunked.sin().sum(), inputs)):
        assert torch.allclose(g_chunk, g_whole, atol=1e-12)


def test_target_parts_cover_every_target_and_edge_once() -> None:
    gen = torch.Generator().manual_seed(0)
    target = torch.randint(3, 40, (500,), generator=gen)  # targets 0-2 and 40-49 without edges
    parts, counts = target_parts(target, 50, 64)
    assert sum(counts) == 50 and len(parts) == len(counts) > 1
    edges = torch.cat(parts)
    assert torch.equal(edges.sort().values, torch.arange(500))
    first = 0
    for part, count in zip(parts, counts, strict=True):
        assert bool(((target[part] >= first) & (target[part] < first + count)).all())
        first += count
    assert target_parts(target, 50, 500) == ([slice(0, 500)], [50])


def test_edge_chunking_does_not_change_outputs(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graph = build_graph(make_scene(2))
    model = make_model()
    with torch.no_grad():
        whole = model(graph)
        layers = [m for m in model.modules() if isinstance(m, GatedAttention)]
        assert len(layers) == 5
        for layer in layers:
            layer.edge_chunk = 37  # every layer's edge set splits into several chunks
        chunked = model(graph)
    for key in whole:
        assert torch.allclose(chunked[key], whole[key], atol=1e-5), key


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
