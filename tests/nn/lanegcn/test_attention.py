"""fokd_pyg/nn/lanegcn/attention.py: radius edges and the distance-gated attention."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fokd_pyg.nn.lanegcn.attention import (
    A2A,
    A2M,
    M2A,
    FusionAttention,
    empty_context,
    radius_edges,
)


def test_radius_edges_per_scene_inclusive() -> None:
    targets = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    t_batch = torch.tensor([0, 0, 1])
    sources = torch.tensor([[3.0, 4.0], [0.0, 6.0], [1.0, 0.0], [2.0, 0.0]])
    s_batch = torch.tensor([0, 0, 1, 0])
    edges = radius_edges(targets, t_batch, sources, s_batch, 5.0, 2)
    # (3, 4) is exactly 5 m from target 0 (kept); source 2 is in the other scene
    assert edges.tolist() == [[0, 3, 2], [0, 0, 2]]
    masked = radius_edges(
        targets, t_batch, sources, s_batch, 5.0, 2, source_mask=torch.tensor([1, 1, 1, 0]).bool()
    )
    assert masked.tolist() == [[0, 2], [0, 2]]
    masked = radius_edges(
        targets, t_batch, sources, s_batch, 5.0, 2, target_mask=torch.tensor([0, 1, 1]).bool()
    )
    assert masked.tolist() == [[2], [2]]
    assert radius_edges(targets, t_batch, sources[:0], s_batch[:0], 5.0, 2).shape == (2, 0)


def test_empty_context() -> None:
    t_batch = torch.tensor([0, 1, 1, 2])
    s_batch = torch.tensor([0, 0, 2])
    assert empty_context(t_batch, s_batch, 3).tolist() == [False, True, True, False]
    mask = torch.tensor([True, True, False])
    assert empty_context(t_batch, s_batch, 3, mask).tolist() == [False, True, True, True]


def _by_hand(layer: FusionAttention, x, ctx, pos, ctx_pos, edges, empty):
    q = layer.query(x)
    agg = [torch.zeros(x.shape[1]) for _ in range(x.shape[0])]
    for j, i in edges.t().tolist():
        rel = layer.rel_embed((pos[i] - ctx_pos[j]).view(1, 2))
        m = layer.msg_out(layer.msg_in(torch.cat([rel, q[i : i + 1], ctx[j : j + 1]], -1)))
        agg[i] = agg[i] + m[0]
    h = layer.self_lin(x) + torch.stack(agg)
    h = torch.stack([h[i] if empty[i] else layer.norm(h[i : i + 1])[0] for i in range(len(h))])
    return F.relu(layer.out(F.relu(h)) + x)


def test_fusion_attention_is_the_formula() -> None:
    torch.manual_seed(0)
    layer = FusionAttention(4, 6)
    x, ctx = torch.randn(3, 4), torch.randn(5, 6)
    pos, ctx_pos = torch.randn(3, 2), torch.randn(5, 2)
    edges = torch.tensor([[0, 1, 4, 4, 2], [0, 0, 0, 1, 1]])  # target 2 gets nothing
    empty = torch.tensor([False, False, True])  # target 2's scene has no context
    with torch.no_grad():
        out = layer(x, ctx, pos, ctx_pos, edges, empty)
        ref = _by_hand(layer, x, ctx, pos, ctx_pos, edges, empty)
        assert torch.allclose(out, ref, atol=1e-5)
        # without context the norm is skipped; with context but no edge it is not
        normed = layer(x, ctx, pos, ctx_pos, edges, torch.zeros(3, dtype=torch.bool))
        assert not torch.allclose(normed[2], out[2]) and torch.allclose(normed[:2], out[:2])


def test_blocks_parameters() -> None:
    assert sum(p.numel() for p in FusionAttention(128, 128).parameters()) == 132_736
    assert sum(p.numel() for p in A2M(128, 128).parameters()) == 282_624
    assert sum(p.numel() for p in M2A(128, 128).parameters()) == 265_472
    assert sum(p.numel() for p in A2A(128, 128).parameters()) == 265_472


def test_a_batch_equals_its_scenes_one_by_one() -> None:
    # scene 0: edges; scene 1: context but no edge (far); scene 2: no context at all
    torch.manual_seed(0)
    block = M2A(8, 8)
    actors = [torch.randn(2, 8), torch.randn(3, 8), torch.randn(1, 8)]
    actor_pos = [torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.randn(3, 2), torch.zeros(1, 2)]
    lanes = [torch.randn(4, 8), torch.randn(2, 8), torch.zeros(0, 8)]
    lane_pos = [torch.randn(4, 2), torch.randn(2, 2) + 50.0, torch.zeros(0, 2)]

    def run(idx: list[int]) -> torch.Tensor:
        x, p = torch.cat([actors[i] for i in idx]), torch.cat([actor_pos[i] for i in idx])
        c, cp = torch.cat([lanes[i] for i in idx]), torch.cat([lane_pos[i] for i in idx])
        xb = torch.cat([torch.full((len(actors[i]),), n) for n, i in enumerate(idx)])
        cb = torch.cat([torch.full((len(lanes[i]),), n) for n, i in enumerate(idx)]).long()
        edges = radius_edges(p, xb.long(), cp, cb, 6.0, len(idx))
        return block(x, c, p, cp, edges, empty_context(xb.long(), cb, len(idx)))

    with torch.no_grad():
        batched = run([0, 1, 2])
        alone = torch.cat([run([0]), run([1]), run([2])])
    assert torch.allclose(batched, alone, atol=1e-6)
