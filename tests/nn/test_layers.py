"""Tests for fokd_pyg/nn/layers.py: dropout masks and their scale."""

from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.nn.layers import Dropout, dropout_multiplier, keep_mask, keep_scale


def test_dropout_rate_scale_and_eval_identity() -> None:
    drop = Dropout(0.25)
    x = torch.ones(200_000)
    torch.manual_seed(0)
    y = drop(x)
    zero_share = (y == 0).float().mean().item()
    assert abs(zero_share - 0.25) < 0.01
    assert torch.allclose(y[y != 0], torch.full_like(y[y != 0], 1 / 0.75))
    assert abs(y.mean().item() - 1.0) < 0.01
    drop.eval()
    assert drop(x) is x


def test_keep_mask_rate_in_every_field_and_independent_neighbours() -> None:
    torch.manual_seed(0)
    n, p = 600_001, 0.1  # not a multiple of the three 16-bit fields per draw
    keep = keep_mask((n,), p, torch.empty(0))
    assert keep.shape == (n,) and keep.dtype == torch.bool
    level = round(p * 65536) / 65536
    sigma = math.sqrt(level * (1 - level) / (n / 3))
    for field in range(3):  # a field with a fixed bit would drop at another rate
        rate = 1.0 - keep[field::3].float().mean().item()
        assert abs(rate - level) < 5 * sigma
    both = (~keep[:-1] & ~keep[1:]).float().mean().item()  # adjacent drops: p^2
    assert abs(both - level**2) < 0.002
    assert keep_scale(p) == pytest.approx(1 / (1 - level))
    assert keep_scale(0.25) == 4 / 3  # 0.25 is a multiple of 2^-16: exact


def test_keep_mask_shapes_and_extremes() -> None:
    like = torch.empty(0)
    assert keep_mask((3, 5, 7), 0.5, like).shape == (3, 5, 7)
    assert keep_mask((4, 4), 0.0, like).all()
    assert not keep_mask((4, 4), 1.0, like).any()
    assert keep_mask((0, 3), 0.1, like).shape == (0, 3)
    assert keep_scale(1.0) == 0.0  # nothing survives: no division by zero
    x = torch.ones(5, 4)
    assert torch.equal(x * dropout_multiplier(x, 1.0), torch.zeros(5, 4))
