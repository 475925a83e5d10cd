"""Tests for fokd_pyg/nn/vectornet/decoder.py: the K-mode Gaussian decoder (positions as
cumulative displacements, scales above ``min_scale``, one logit per mode, its tap)."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.nn.vectornet.decoder import GaussianDecoder


def _decoder(**kwargs: float) -> GaussianDecoder:
    torch.manual_seed(0)
    return GaussianDecoder(in_dim=12, dim=8, future_steps=5, num_modes=3, **kwargs).eval()


def test_positions_are_the_cumulative_sum_of_the_displacement_head() -> None:
    decoder = _decoder()
    context = torch.randn(4, 12)
    loc, scale, pi = decoder(context)
    assert loc.shape == scale.shape == (4, 3, 5, 2) and pi.shape == (4, 3)
    with torch.no_grad():
        hidden = decoder.hidden(decoder.context(context).unsqueeze(1) + decoder.mode_embed)
        steps = decoder.loc(hidden).view(4, 3, 5, 2)
    torch.testing.assert_close(loc[:, :, 0], steps[:, :, 0])  # the first step: one displacement
    torch.testing.assert_close(loc, steps.cumsum(dim=2))
    torch.testing.assert_close(loc[:, :, 1:] - loc[:, :, :-1], steps[:, :, 1:])


def test_scale_is_elu_plus_one_plus_min_scale() -> None:
    decoder = _decoder(min_scale=0.25)
    last = decoder.scale[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([-1e3, 0.0] * 5))  # x: ELU -> -1; y: ELU(0) = 0
    _, scale, _ = decoder(torch.randn(2, 12))
    assert scale[..., 0].flatten().tolist() == pytest.approx([0.25] * 30)
    assert scale[..., 1].flatten().tolist() == pytest.approx([1.25] * 30)


def test_every_agent_is_decoded_alone_and_the_modes_differ() -> None:
    decoder = _decoder()
    context = torch.randn(3, 12)
    loc, _, pi = decoder(context)
    changed = context.clone()
    changed[2] += 1.0
    loc2, _, pi2 = decoder(changed)
    torch.testing.assert_close(loc2[:2], loc[:2])
    torch.testing.assert_close(pi2[:2], pi[:2])
    assert not torch.allclose(loc2[2], loc[2])
    # the learned mode embeddings make K different trajectories and logits per agent
    assert not torch.allclose(loc[:, 0], loc[:, 1]) and not torch.allclose(pi[:, 0], pi[:, 1])


def test_the_decoder_hidden_tap_is_per_agent_and_mode() -> None:
    decoder = _decoder()
    mask = torch.tensor([True, False, True, True])
    with TapRecorder(decoder) as taps:
        decoder(torch.randn(4, 12), mask)
    assert set(taps) == {"decoder_hidden"}
    assert taps["decoder_hidden"].value.shape == (4, 3, 8)
    assert torch.equal(taps["decoder_hidden"].mask, mask)
    assert (taps["decoder_hidden"].value >= 0).all()  # after the ReLU
