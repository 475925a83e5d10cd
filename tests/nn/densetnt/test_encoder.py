"""Tests for the DenseTNT encoder: dense attention, the polyline subgraph (clean and
official padding), the two-head global graph's per-head decomposition, A2L, frames."""

from __future__ import annotations

import math

import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.graph import SceneGraph
from fokd_pyg.nn.densetnt.encoder import DenseTNTEncoder
from fokd_pyg.nn.densetnt.global_graph import MultiHeadGlobalGraph
from fokd_pyg.nn.densetnt.layers import DenseAttention
from fokd_pyg.nn.densetnt.subgraph import PolylineSubgraph
from fokd_pyg.nn.densetnt.vectors import focal_frame, focal_index, to_frame


def test_dense_attention_is_multi_head_softmax_attention() -> None:
    torch.manual_seed(0)
    att = DenseAttention(8, num_heads=2)
    q, k = torch.randn(1, 3, 8), torch.randn(1, 5, 8)
    mask = torch.tensor([[True, True, False, True, False]])
    out = att(q, k, mask)
    qq, kk, vv = att.query(q), att.key(k), att.value(k)
    heads = []
    for h in range(2):
        sl = slice(4 * h, 4 * h + 4)
        s = qq[..., sl] @ kk[..., sl].transpose(-1, -2) / 2.0
        w = torch.softmax(s.masked_fill(~mask[:, None], float("-inf")), -1)
        heads.append(w @ vv[..., sl])
    assert torch.allclose(out, torch.cat(heads, -1), atol=1e-6)
    assert att(q, k, torch.zeros(1, 5, dtype=torch.bool)).abs().sum() == 0


def _polylines(lengths: list[int], dim: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    vectors = torch.randn(sum(lengths), dim, generator=g)
    polyline = torch.repeat_interleave(torch.arange(len(lengths)), torch.tensor(lengths))
    return vectors, polyline


def test_clean_subgraph_ignores_padding() -> None:
    torch.manual_seed(0)
    sub = PolylineSubgraph(16, depth=3)
    vectors, polyline = _polylines([2, 7], 16)
    together = sub(vectors, polyline, 2)
    alone = sub(vectors[:2], polyline[:2], 1)
    assert torch.allclose(together[0], alone[0], atol=1e-6)


def _official_subgraph(sub: PolylineSubgraph, polylines: list[torch.Tensor]) -> torch.Tensor:
    """The official scene-level subgraph: zero-padded to the longest polyline, an
    attention mask of ones on ``[:len, :len]`` added as ``-10000 (1 - mask)``, keys
    without bias, max over every row."""
    width = max(p.shape[0] for p in polylines)
    x = torch.zeros(len(polylines), width, polylines[0].shape[1])
    mask = torch.zeros(len(polylines), width, width)
    for i, p in enumerate(polylines):
        x[i, : p.shape[0]] = p
        mask[i, : p.shape[0], : p.shape[0]] = 1.0
    h = sub.layer_0_again(sub.layer_0(x))
    for att, norm in zip(sub.layers, sub.norms):
        heads, d = att.num_heads, att.head_dim
        q = att.query(h).view(*h.shape[:2], heads, d).transpose(1, 2)
        k = torch.nn.functional.linear(h, att.key.weight).view(*h.shape[:2], heads, d)
        v = att.value(h).view(*h.shape[:2], heads, d).transpose(1, 2)
        s = (q / math.sqrt(d)) @ k.permute(0, 2, 3, 1) + (1.0 - mask[:, None]) * -10000.0
        out = (torch.softmax(s, -1) @ v).transpose(1, 2).reshape(h.shape)
        h = norm(torch.relu(out) + h)
    return h.max(dim=1).values


def test_official_padding_reproduces_the_official_subgraph() -> None:
    torch.manual_seed(1)
    sub = PolylineSubgraph(16, depth=3, key_bias=False)
    vectors, polyline = _polylines([3, 6, 1, 4], 16, seed=2)
    # scene 0: polylines 0, 1 padded to 6; scene 1: polylines 2, 3 padded to 4
    lengths = torch.bincount(polyline)
    pad = torch.tensor([6, 6, 4, 4])
    ours = sub(vectors, polyline, 4, pad)
    parts = list(vectors.split(lengths.tolist()))
    expect = torch.cat([_official_subgraph(sub, parts[:2]), _official_subgraph(sub, parts[2:])])
    assert torch.allclose(ours, expect, atol=1e-6)
    clean = sub(vectors, polyline, 4)
    assert not torch.allclose(clean[0], ours[0], atol=1e-3)  # padding changes the short one
    assert torch.allclose(clean[1], ours[1], atol=1e-5)  # the longest has no padding


@pytest.mark.parametrize("second_branch", [False, True])
def test_the_global_graph_decomposes_per_head(second_branch: bool) -> None:
    torch.manual_seed(0)
    graph = MultiHeadGlobalGraph(16, 2, second_branch=second_branch)
    agent, agent_batch = torch.randn(5, 16), torch.tensor([0, 0, 0, 1, 1])
    lanes = None if second_branch else torch.randn(7, 16)
    lane_batch = None if second_branch else torch.tensor([0, 0, 0, 0, 1, 1, 1])
    out = graph(agent, agent_batch, lanes, lane_batch)
    assert out.global_feature.shape == (5, 16) and out.agent_weight.shape == (5, 2)
    for h, head in enumerate(out.heads):
        rebuilt = (
            head.agent_weight[:, None] * head.agent_feature
            + head.map_weight[:, None] * head.map_feature
        )
        assert torch.allclose(head.global_feature, rebuilt, atol=1e-6)
        sl = slice(8 * h, 8 * h + 8)
        assert torch.equal(out.global_feature[:, sl], head.global_feature)
        assert torch.equal(out.agent_feature[:, sl], head.agent_feature)
        assert torch.equal(out.map_feature[:, sl], head.map_feature)
    assert torch.allclose(out.agent_weight + out.map_weight, torch.ones(5, 2), atol=1e-6)
    assert not torch.allclose(out.agent_weight[:, 0], out.agent_weight[:, 1])  # own softmax


def test_each_head_is_a_plain_softmax_attention_over_the_scene() -> None:
    torch.manual_seed(0)
    graph = MultiHeadGlobalGraph(16, 2)
    agent, lanes = torch.randn(3, 16), torch.randn(4, 16)
    out = graph(agent, torch.zeros(3, dtype=torch.long), lanes, torch.zeros(4, dtype=torch.long))
    keys = torch.cat([agent, lanes])
    heads = []
    for head in graph.heads:
        q, k, v = head.lin_q(agent), head.lin_k(keys), head.lin_v(keys)
        heads.append(torch.softmax(q @ k.T / math.sqrt(8), -1) @ v)
    assert torch.allclose(out.global_feature, torch.cat(heads, -1), atol=1e-5)


def test_the_focal_frame_puts_the_focal_agent_at_the_origin_heading_up(
    graphs: list[SceneGraph],
) -> None:
    data = graphs[0]
    origin, angle = focal_frame(data)
    focal = int(focal_index(data))
    track = data["agent"].pos[focal]
    local = to_frame(track, torch.zeros(track.shape[0], dtype=torch.long), (origin, angle))
    assert local[-1].abs().max() < 1e-5
    direction = local[-1] + local[-2] - local[-5] - local[-6]
    assert abs(direction[0].item()) < 1e-4 and direction[1].item() > 0


def test_a2l_reads_only_its_scene(graphs: list[SceneGraph]) -> None:
    torch.manual_seed(0)
    enc = DenseTNTEncoder(32, depth=1).eval()
    batch = Batch.from_data_list(graphs)
    lane, lane_batch = torch.randn(6, 32), torch.tensor([0, 0, 0, 1, 1, 1])
    focal = torch.randn(2, 32)
    fused = enc.fuse_lanes(lane, lane_batch, focal)
    other = lane.clone()
    other[3:] += 1.0
    focal2 = focal.clone()
    focal2[1] += 1.0
    assert torch.allclose(enc.fuse_lanes(other, lane_batch, focal2)[:3], fused[:3], atol=1e-6)
    with torch.no_grad():
        out = enc(batch, focal_frame(batch))
    assert out.agent.shape == (batch["agent"].num_nodes, 32)
    assert out.lane.shape == out.lane_states.shape == (out.lanes.num_polylines, 32)
    assert int(out.lanes.lengths().max()) <= 9
