"""Tests for fokd_pyg/nn/densetnt/global_graph.py: the two-head global graph and its
per-head agent / map decomposition."""

from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.nn.densetnt.global_graph import MultiHeadGlobalGraph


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
