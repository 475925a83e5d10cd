"""Tests for fokd_pyg/nn/hivt/edges.py: the agent-agent edges built inside the model."""

from __future__ import annotations

import torch

from fokd_pyg.nn.hivt.edges import agent_step_edges, current_pairs, scene_pairs


def test_scene_pairs_stay_within_scenes_for_any_node_order() -> None:
    batch = torch.tensor([1, 0, 1, 2, 0, 1])
    pairs = scene_pairs(batch)
    expected = {(i, j) for i in range(6) for j in range(6) if i != j and batch[i] == batch[j]}
    assert {tuple(p) for p in pairs.t().tolist()} == expected
    assert pairs.shape[1] == len(expected) == 2 * 3 + 2 + 0


def test_agent_step_edges_match_a_brute_force_loop() -> None:
    gen = torch.Generator().manual_seed(0)
    n, steps, radius = 5, 4, 3.0
    pos = torch.rand(n, steps, 2, generator=gen) * 5
    observed = torch.rand(n, steps, generator=gen) > 0.3
    edge_index, rel, dst_agent = agent_step_edges(
        scene_pairs(torch.zeros(n, dtype=torch.long)), pos, observed, radius
    )
    expected = {}
    for t in range(steps):
        for j in range(n):
            for i in range(n):
                d = pos[j, t] - pos[i, t]
                if i != j and observed[i, t] and observed[j, t] and d.norm() < radius:
                    expected[(t * n + j, t * n + i)] = d
    got = {tuple(e): r for e, r in zip(edge_index.t().tolist(), rel, strict=True)}
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert torch.allclose(got[key], value)
    assert torch.equal(dst_agent, edge_index[1] % n)
    now = current_pairs(scene_pairs(torch.zeros(n, dtype=torch.long)), observed[:, -1])
    assert bool(observed[now, -1].all())
    assert now.shape[1] == int(observed[:, -1].sum()) * (int(observed[:, -1].sum()) - 1)
