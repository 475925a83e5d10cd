"""fokd_pyg/nn/lanegcn/lane_conv.py: the lane convolution against its formula."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fokd_pyg.nn.lanegcn.lane_conv import (
    LaneConvLayer,
    LaneConvStack,
    MapNet,
    relation_conv,
    relation_edges,
)


def _by_hand(layer: LaneConvLayer, x: torch.Tensor, edges: torch.Tensor, types: torch.Tensor):
    """``relu(out(relu(norm(X W_0 + sum_r A_r X W_r))) + X)``, edge by edge."""
    y = x @ layer.conv.root
    rows = [y[i] for i in range(x.shape[0])]
    for (src, dst), r in zip(edges.t().tolist(), types.tolist()):
        rows[dst] = rows[dst] + x[src] @ layer.conv.weight[r]
    y = torch.stack(rows)
    return F.relu(layer.out(F.relu(layer.norm(y))) + x)


def test_lane_conv_layer_is_the_relation_sum() -> None:
    torch.manual_seed(0)
    layer = LaneConvLayer(4, num_relations=3)
    x = torch.randn(5, 4)
    edges = torch.tensor([[0, 1, 2, 2, 4, 0], [1, 2, 3, 3, 0, 0]])
    types = torch.tensor([0, 0, 1, 2, 2, 1])
    with torch.no_grad():
        assert torch.allclose(layer(x, edges, types), _by_hand(layer, x, edges, types), atol=1e-5)
        empty = torch.zeros(2, 0, dtype=torch.long), torch.zeros(0, dtype=torch.long)
        assert torch.allclose(layer(x, *empty), _by_hand(layer, x, *empty), atol=1e-5)
    assert layer.conv.bias is None and layer.conv.weight.shape == (3, 4, 4)


def test_lane_conv_parameters_and_empty_map() -> None:
    assert sum(p.numel() for p in LaneConvStack(128, 14).parameters()) == 1_050_624
    net = MapNet(128, 14)
    assert sum(p.numel() for p in net.parameters()) == 1_084_672
    no_edges = torch.zeros(2, 0, dtype=torch.long), torch.zeros(0, dtype=torch.long)
    assert net(torch.zeros(0, 2), torch.zeros(0, 2), *no_edges).shape == (0, 128)
    assert net(torch.randn(3, 2), torch.randn(3, 2), *no_edges).shape == (3, 128)


def test_relation_conv_is_rgcn_conv_values_and_gradients() -> None:
    torch.manual_seed(0)
    layer = LaneConvLayer(8, num_relations=4)  # relation 3 has no edge
    x = torch.randn(30, 8, requires_grad=True)
    edges = torch.randint(0, 30, (2, 80))
    edges[:, -1] = edges[:, 0]  # a duplicate edge counts twice
    types = torch.randint(0, 3, (80,))
    types[-1] = types[0]
    relations = relation_edges(edges, types, 4)
    assert relations[3] is None
    assert all(bool((r.target.diff() > 0).all()) for r in relations if r is not None)
    ours = relation_conv(x, relations, layer.conv.weight, layer.conv.root)
    ref = layer.conv(x, edges, types)  # PyG's RGCNConv on the same parameters
    assert torch.allclose(ours, ref, atol=1e-5)
    params = [x, layer.conv.weight, layer.conv.root]
    grads = torch.autograd.grad(ours.square().sum(), params)
    refs = torch.autograd.grad(ref.square().sum(), params)
    for g, r in zip(grads, refs, strict=True):
        assert torch.allclose(g, r, atol=1e-4)
    stack = LaneConvStack(8, 4, num_layers=2)
    assert torch.equal(stack(x, edges, types), stack(x, edges, types, relations))
