"""Tests for fokd_pyg/nn/densetnt/layers.py: dense masked multi-head attention, the node
MLP, the residual-concatenation head and the goal encoder."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.nn.densetnt.layers import DenseAttention, PointSubGraph, ResCatHead, mlp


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


def test_dense_attention_refuses_a_width_the_heads_do_not_divide() -> None:
    with pytest.raises(ValueError, match="dim 10 is not a multiple of num_heads 3"):
        DenseAttention(10, num_heads=3)


def test_the_key_bias_cancels_in_the_softmax_and_a_score_bias_masks() -> None:
    torch.manual_seed(0)
    with_bias = DenseAttention(8, num_heads=2)
    without = DenseAttention(8, num_heads=2, key_bias=False)
    without.load_state_dict(with_bias.state_dict())
    q, k = torch.randn(2, 3, 8), torch.randn(2, 5, 8)
    torch.testing.assert_close(with_bias(q, k), without(q, k))
    # a large negative score bias on the last two keys is a mask of the first three
    bias = torch.zeros(2, 3, 5)
    bias[..., 3:] = -1e9
    mask = torch.tensor([True, True, True, False, False]).expand(2, 5)
    torch.testing.assert_close(with_bias(q, k, score_bias=bias), with_bias(q, k, mask))
    # a [B, Q, S] mask: query 0 sees key 1 only, so it reads key 1's value
    only = torch.zeros(2, 3, 5, dtype=torch.bool)
    only[:, 0, 1] = True
    only[:, 1:] = True
    out = with_bias(q, k, only)
    torch.testing.assert_close(out[:, 0], with_bias.value(k)[:, 1])


def test_mlp_is_relu_of_layer_norm_of_linear() -> None:
    torch.manual_seed(0)
    layer = mlp(6, 4)
    x = torch.randn(3, 6)
    linear, norm = layer[0], layer[1]
    expect = torch.relu(torch.nn.functional.layer_norm(linear(x), (4,), norm.weight, norm.bias))
    torch.testing.assert_close(layer(x), expect)
    assert mlp(5)[0].out_features == 5  # the width defaults to the input's


def test_res_cat_head_concatenates_the_input_and_its_mlp() -> None:
    torch.manual_seed(0)
    head = ResCatHead(hidden_dim=4, in_dim=6, out_dim=3)
    x = torch.randn(2, 7, 6)
    hidden: list[torch.Tensor] = []
    out = head(x, hidden)
    assert out.shape == (2, 7, 3) and len(hidden) == 1 and hidden[0].shape == (2, 7, 4)
    torch.testing.assert_close(hidden[0], head.mlp(x))
    torch.testing.assert_close(out, head.fc(torch.cat([x, head.mlp(x)], -1)))


def test_point_subgraph_reads_the_first_half_of_the_agent_feature() -> None:
    torch.manual_seed(0)
    encoder = PointSubGraph(8)
    goals, agent = torch.randn(5, 2), torch.randn(8)
    out = encoder(goals, agent)
    assert out.shape == (5, 8)
    other = agent.clone()
    other[4:] += 3.0  # the half it does not read
    torch.testing.assert_close(encoder(goals, other), out)
    other[:4] += 3.0
    assert not torch.allclose(encoder(goals, other), out)
    torch.testing.assert_close(encoder(goals[2:3], agent), out[2:3])  # goals are independent
