"""Tests for fokd_pyg/nn/hivt/decoder.py: HiVT's multimodal MLP decoder (shapes, the
Laplace scale floor, mode logits from local and global embeddings, its tap)."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.nn.hivt.decoder import MLPDecoder
from fokd_pyg.nn.taps import TapRecorder

K, N, D, T = 3, 4, 8, 5


def _decoder(**kwargs: float) -> MLPDecoder:
    torch.manual_seed(0)
    return MLPDecoder(D, D, T, K, **kwargs).eval()


def test_outputs_are_the_heads_of_the_shared_hidden_feature() -> None:
    decoder = _decoder()
    local, global_ = torch.randn(N, D), torch.randn(K, N, D)
    loc, scale, pi = decoder(local, global_)
    assert loc.shape == scale.shape == (K, N, T, 2) and pi.shape == (N, K)
    with torch.no_grad():
        hidden = decoder.aggr_embed(torch.cat([global_, local.expand(K, N, D)], -1))
        logits = decoder.pi(torch.cat([local.expand(K, N, D), global_], -1)).squeeze(-1).t()
    torch.testing.assert_close(loc, decoder.loc(hidden).view(K, N, T, 2))  # positions, no sum
    torch.testing.assert_close(pi, logits)


def test_modes_differ_only_through_the_global_embedding() -> None:
    decoder = _decoder()
    local = torch.randn(N, D)
    same = torch.randn(1, N, D).expand(K, N, D)
    loc, scale, pi = decoder(local, same)
    for k in range(1, K):
        torch.testing.assert_close(loc[k], loc[0])
        torch.testing.assert_close(pi[:, k], pi[:, 0])
    loc2, _, _ = decoder(local, torch.randn(K, N, D))
    assert not torch.allclose(loc2[0], loc2[1])


def test_the_scale_is_elu_plus_one_plus_min_scale() -> None:
    decoder = _decoder(min_scale=0.5)
    with torch.no_grad():
        decoder.scale[-1].weight.zero_()
        decoder.scale[-1].bias.copy_(torch.tensor([-1e3, 1.0] * T))  # ELU: -1 and 1
    _, scale, _ = decoder(torch.randn(N, D), torch.randn(K, N, D))
    assert scale[..., 0].flatten().tolist() == pytest.approx([0.5] * (K * N * T))
    assert scale[..., 1].flatten().tolist() == pytest.approx([2.5] * (K * N * T))


def test_the_decoder_hidden_tap_is_agents_first() -> None:
    decoder = _decoder()
    local, global_ = torch.randn(N, D), torch.randn(K, N, D)
    mask = torch.tensor([True, True, False, True])
    with TapRecorder(decoder) as taps:
        decoder(local, global_, mask)
    hidden = decoder.aggr_embed(torch.cat([global_, local.expand(K, N, D)], -1))
    torch.testing.assert_close(taps["decoder_hidden"].value, hidden.transpose(0, 1))
    assert torch.equal(taps["decoder_hidden"].mask, mask)
