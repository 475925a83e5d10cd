"""Tests for fokd_pyg/nn/hivt/embedding.py: the single- and multiple-input embeddings
(the fused sum of per-input MLPs equals the plain one, inputs untouched, arity checked)."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.nn.hivt.embedding import MultipleInputEmbedding, SingleInputEmbedding


def test_multiple_input_embedding_is_the_sum_of_its_mlps_and_categories() -> None:
    torch.manual_seed(0)
    embed = MultipleInputEmbedding([2, 3], 16)
    for module in embed.module_list:  # HiVT's init zeroes biases: make them count
        torch.nn.init.normal_(module[3].bias)
    xs = [torch.randn(5, 2), torch.randn(5, 3)]
    cats = [torch.randn(5, 16), torch.randn(5, 16)]
    before = [x.clone() for x in xs + cats]
    out = embed(xs, cats)
    summed = embed.module_list[0](xs[0]) + embed.module_list[1](xs[1]) + cats[0] + cats[1]
    torch.testing.assert_close(out, embed.aggr_embed(summed), atol=1e-5, rtol=1e-5)
    without = embed.aggr_embed(embed.module_list[0](xs[0]) + embed.module_list[1](xs[1]))
    torch.testing.assert_close(embed(xs), without, atol=1e-5, rtol=1e-5)
    for got, want in zip(xs + cats, before):
        assert torch.equal(got, want)  # the inputs are not modified


def test_multiple_input_embedding_counts_its_inputs() -> None:
    embed = MultipleInputEmbedding([2, 2], 8)
    with pytest.raises(ValueError, match="expected 2 continuous inputs, got 1"):
        embed([torch.randn(3, 2)])


def test_single_input_embedding_ends_in_a_layer_norm() -> None:
    torch.manual_seed(0)
    embed = SingleInputEmbedding(2, 32)
    out = embed(torch.randn(7, 4, 2) * 10)
    assert out.shape == (7, 4, 32)
    # HiVT's initialisation: unit LayerNorm, zero biases -> rows of mean 0 and variance 1
    torch.testing.assert_close(out.mean(-1), torch.zeros(7, 4), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.var(-1, unbiased=False), torch.ones(7, 4), atol=1e-3, rtol=0)
    assert all(m.bias.abs().sum() == 0 for m in embed.modules() if isinstance(m, torch.nn.Linear))
