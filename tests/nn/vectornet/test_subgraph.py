"""Tests for fokd_pyg/nn/vectornet/subgraph.py: the polyline subgraph (node MLP, max-pool,
concatenation)."""

from __future__ import annotations

import torch

from fokd_pyg.nn.vectornet.subgraph import PolylineSubgraph


def test_subgraph_is_order_invariant_within_and_independent_across_polylines() -> None:
    torch.manual_seed(0)
    net = PolylineSubgraph(5, hidden_dim=8, num_layers=3)
    x = torch.randn(7, 5)
    polyline = torch.tensor([0, 0, 0, 1, 1, 2, 2])
    out = net(x, polyline, 3)
    assert out.shape == (3, 16)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(3))
    perm = torch.tensor([2, 0, 1, 4, 3, 6, 5])
    torch.testing.assert_close(net(x[perm], polyline[perm], 3), out)
    changed = x.clone()
    changed[5:] += 3.0  # only polyline 2
    new = net(changed, polyline, 3)
    torch.testing.assert_close(new[:2], out[:2])
    assert not torch.allclose(new[2], out[2])
