"""fokd_pyg/nn/lanegcn/layers.py: hand cases of the normed linear / convolution blocks."""

from __future__ import annotations

import torch

from fokd_pyg.nn.lanegcn.layers import (
    ConvNorm1d,
    LinearNorm,
    LinearRes,
    PointEmbed,
    ResBlock1d,
    RowNorm,
)


def _row_norm(x: torch.Tensor) -> torch.Tensor:
    """``GroupNorm(1)`` with unit affine parameters, by hand."""
    flat = x.reshape(x.shape[0], -1)
    mean = flat.mean(1, keepdim=True)
    var = flat.var(1, unbiased=False, keepdim=True)
    return ((flat - mean) / torch.sqrt(var + 1e-5)).view(x.shape)


def test_linear_norm_normalises_each_row() -> None:
    layer = LinearNorm(3, 3, act=False)
    with torch.no_grad():
        layer.linear.weight.copy_(torch.eye(3))
    x = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 6.0]])
    assert torch.allclose(layer(x), _row_norm(x), atol=1e-6)
    layer.act = True
    assert torch.allclose(layer(x), _row_norm(x).clamp(min=0.0), atol=1e-6)
    assert torch.allclose(layer(x[1:]), layer(x)[1:])  # rows do not mix
    assert layer.linear.bias is None


def test_linear_res_is_the_identity_on_a_zero_branch() -> None:
    block = LinearRes(4)
    with torch.no_grad():
        block.linear2.weight.zero_()  # the branch's norm of a zero row is its bias (0)
    x = torch.tensor([[1.0, -2.0, 3.0, -4.0]])
    assert torch.allclose(block(x), x.clamp(min=0.0))
    assert sum(p.numel() for p in LinearRes(128).parameters()) == 33_280


def test_res_block_shapes_and_shortcut() -> None:
    down = ResBlock1d(3, 32, stride=2)
    assert down(torch.randn(4, 3, 20)).shape == (4, 32, 10)
    assert down(torch.randn(4, 3, 5)).shape == (4, 32, 3)
    assert down.skip_conv is not None and down.skip_conv.kernel_size == (1,)
    same = ResBlock1d(8, 8)
    assert same.skip_conv is None and same.skip_norm is None
    with torch.no_grad():
        same.conv2.weight.zero_()
    x = torch.randn(2, 8, 6)
    assert torch.allclose(same(x), x.clamp(min=0.0))


def test_conv_norm_and_point_embed() -> None:
    conv = ConvNorm1d(2, 5, act=False)
    x = torch.randn(3, 2, 7)
    out = conv(x)
    assert out.shape == (3, 5, 7) and conv.conv.bias is None
    assert torch.allclose(out.mean((1, 2)), torch.zeros(3), atol=1e-5)  # normed per sequence
    embed = PointEmbed(6, act=True)
    v = torch.randn(9, 2)
    assert embed(v).shape == (9, 6) and bool((embed(v) >= 0).all())
    assert sum(p.numel() for p in PointEmbed(128, act=False).parameters()) == 17_024


def test_row_norm_is_group_norm_with_one_group() -> None:
    torch.manual_seed(0)
    ref, norm = torch.nn.GroupNorm(1, 16), RowNorm(16)
    with torch.no_grad():
        ref.weight.uniform_(0.5, 1.5)
        ref.bias.normal_()
    norm.load_state_dict(ref.state_dict())
    assert list(norm.state_dict()) == ["weight", "bias"]
    for shape in ((7, 16), (5, 16, 4)):  # rows (layer norm) and sequences (GroupNorm)
        x = (torch.randn(shape) * 3 + 1).requires_grad_()
        out, expected = norm(x), ref(x)
        assert torch.allclose(out, expected, atol=1e-5), shape
        grads = torch.autograd.grad(out.square().sum(), [x, norm.weight, norm.bias])
        refs = torch.autograd.grad(expected.square().sum(), [x, ref.weight, ref.bias])
        for g, r in zip(grads, refs, strict=True):
            assert torch.allclose(g, r, atol=1e-4), shape
