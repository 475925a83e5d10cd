"""Tests for fokd_pyg/nn/vectornet/global_graph.py: scene edges, the joint softmax over
agent and map keys and its equivalent agent / map decomposition, the student's second
branch."""

from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.nn.vectornet.global_graph import GlobalGraph, scene_edges


def test_scene_edges_join_every_pair_of_one_scene() -> None:
    src = torch.tensor([1, 0, 1, 2])
    dst = torch.tensor([0, 1, 1])
    edges = scene_edges(src, dst)
    pairs = sorted(map(tuple, edges.t().tolist()))
    assert pairs == [(0, 1), (0, 2), (1, 0), (2, 1), (2, 2)]
    assert scene_edges(torch.zeros(0, dtype=torch.long), dst).shape == (2, 0)


def dense_reference(graph: GlobalGraph, agent, agent_batch, lanes, lane_batch):
    """The joint softmax and its split computed scene by scene with dense matrices."""
    out = []
    for b in agent_batch.unique():
        a, m = agent[agent_batch == b], lanes[lane_batch == b]
        q = graph.lin_q(a)
        keys = torch.cat([graph.lin_k(a), graph.lin_k(m)])
        values = torch.cat([graph.lin_v(a), graph.lin_v(m)])
        scale = graph.attention.score_scale
        scale = 1.0 / math.sqrt(q.shape[1]) if scale is None else scale
        w = torch.softmax(q @ keys.t() * scale, dim=1)  # [n, n + m]
        wa, wm = w[:, : a.shape[0]], w[:, a.shape[0] :]
        fa = wa @ values[: a.shape[0]] / wa.sum(1, keepdim=True)
        fm = wm @ values[a.shape[0] :] / wm.sum(1, keepdim=True).clamp_min(1e-300)
        out.append((w @ values, fa, fm, wa.sum(1), wm.sum(1)))
    return [torch.cat(parts) for parts in zip(*out)]


@pytest.mark.parametrize("score_scale", [None, 1.0])
def test_joint_softmax_decomposition_float64_with_a_scene_without_map(
    score_scale: float | None,
) -> None:
    torch.manual_seed(0)
    graph = GlobalGraph(12, 8, score_scale=score_scale).double()
    agent_batch = torch.tensor([0, 0, 0, 1, 1, 2])
    lane_batch = torch.tensor([0, 0, 0, 0, 2, 2])  # scene 1 has no map polyline
    agent, lanes = torch.randn(6, 12).double(), torch.randn(6, 12).double()
    out = graph(agent, agent_batch, lanes, lane_batch)
    # weights: one softmax per query over agent + map keys
    per_query = torch.zeros(6).double().index_add_(0, out.edge_index[1], out.weights)
    torch.testing.assert_close(per_query, torch.ones(6).double())
    torch.testing.assert_close(out.agent_weight + out.map_weight, torch.ones(6).double())
    # the identity f_global = W_a f_e_a + W_m f_e_m
    rebuilt = (
        out.agent_weight[:, None] * out.agent_feature + out.map_weight[:, None] * out.map_feature
    )
    torch.testing.assert_close(out.global_feature, rebuilt, rtol=1e-12, atol=1e-12)
    # against an independent dense computation
    ref = dense_reference(graph, agent, agent_batch, lanes, lane_batch)
    for got, want in zip(
        (out.global_feature, out.agent_feature, out.map_feature, out.agent_weight, out.map_weight),
        ref,
    ):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
    # scene 1: no map keys -> W_m = 0, f_e_m = 0, f_global = f_e_a, no NaN
    assert torch.all(out.map_weight[3:5] == 0) and torch.all(out.map_feature[3:5] == 0)
    torch.testing.assert_close(out.global_feature[3:5], out.agent_feature[3:5])
    assert torch.isfinite(out.map_feature).all()


def test_student_second_branch_splits_the_same_way() -> None:
    torch.manual_seed(1)
    graph = GlobalGraph(12, 8, second_branch=True).double()
    agent_batch = torch.tensor([0, 0, 1])
    agent = torch.randn(3, 12).double()
    out = graph(agent, agent_batch)
    assert int(out.is_map.sum()) == 3  # every agent once more, as a "map" key
    assert (out.map_weight > 0).all()
    rebuilt = (
        out.agent_weight[:, None] * out.agent_feature + out.map_weight[:, None] * out.map_feature
    )
    torch.testing.assert_close(out.global_feature, rebuilt, rtol=1e-12, atol=1e-12)
    # the map feature is a convex combination of the second-branch values
    second = graph.lin_v_agent_map(agent)
    torch.testing.assert_close(out.map_feature[2], second[2])  # alone in its scene
    with pytest.raises(ValueError, match="no map polylines"):
        graph(agent, agent_batch, agent, agent_batch)
