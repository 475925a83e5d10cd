"""Tests for fokd_pyg/nn/hivt/temporal_encoder.py: attention with dropout on the weights."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fokd_pyg.nn.hivt.temporal_encoder import dropout_attention


def test_dropout_attention_is_attention_and_unbiased() -> None:
    torch.manual_seed(0)
    q, k, v = (torch.randn(3, 2, 6, 4, dtype=torch.float64) for _ in range(3))
    expected = F.scaled_dot_product_attention(q, k, v, is_causal=True)
    torch.testing.assert_close(dropout_attention(q, k, v, 0.0, causal=True), expected)
    last = F.scaled_dot_product_attention(q[:, :, -1:], k, v)
    torch.testing.assert_close(dropout_attention(q[:, :, -1:], k, v, 0.0, causal=False), last)
    # with dropout on the weights: the mean over draws is the attention itself
    mean = torch.stack([dropout_attention(q, k, v, 0.5, causal=True) for _ in range(4000)]).mean(0)
    torch.testing.assert_close(mean, expected, atol=0.08, rtol=0.0)
    # causal: a query never sees a later key, dropout or not
    v_later = v.clone()
    v_later[:, :, 3:] += 100.0
    torch.manual_seed(1)
    a = dropout_attention(q, k, v, 0.3, causal=True)
    torch.manual_seed(1)
    b = dropout_attention(q, k, v_later, 0.3, causal=True)
    torch.testing.assert_close(a[:, :, :3], b[:, :, :3])
