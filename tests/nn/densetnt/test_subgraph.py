"""Tests for fokd_pyg/nn/densetnt/subgraph.py: the polyline subgraph, clean and with the
official padding."""

from __future__ import annotations

import math

import torch

from fokd_pyg.nn.densetnt.subgraph import PolylineSubgraph


def _polylines(lengths: list[int], dim: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    vectors = torch.randn(sum(lengths), dim, generator=g)
    polyline = torch.repeat_interleave(torch.arange(len(lengths)), torch.tensor(lengths))
    return vectors, polyline


def test_clean_subgraph_ignores_padding() -> None:
    torch.manual_seed(0)
    sub = PolylineSubgraph(16, depth=3)
    vectors, polyline = _polylines([2, 7], 16)
    together = sub(vectors, polyline, 2)
    alone = sub(vectors[:2], polyline[:2], 1)
    assert torch.allclose(together[0], alone[0], atol=1e-6)


def _official_subgraph(sub: PolylineSubgraph, polylines: list[torch.Tensor]) -> torch.Tensor:
    """The official scene-level subgraph: zero-padded to the longest polyline, an
    attention mask of ones on ``[:len, :len]`` added as ``-10000 (1 - mask)``, keys
    without bias, max over every row."""
    width = max(p.shape[0] for p in polylines)
    x = torch.zeros(len(polylines), width, polylines[0].shape[1])
    mask = torch.zeros(len(polylines), width, width)
    for i, p in enumerate(polylines):
        x[i, : p.shape[0]] = p
        mask[i, : p.shape[0], : p.shape[0]] = 1.0
    h = sub.layer_0_again(sub.layer_0(x))
    for att, norm in zip(sub.layers, sub.norms):
        heads, d = att.num_heads, att.head_dim
        q = att.query(h).view(*h.shape[:2], heads, d).transpose(1, 2)
        k = torch.nn.functional.linear(h, att.key.weight).view(*h.shape[:2], heads, d)
        v = att.value(h).view(*h.shape[:2], heads, d).transpose(1, 2)
        s = (q / math.sqrt(d)) @ k.permute(0, 2, 3, 1) + (1.0 - mask[:, None]) * -10000.0
        out = (torch.softmax(s, -1) @ v).transpose(1, 2).reshape(h.shape)
        h = norm(torch.relu(out) + h)
    return h.max(dim=1).values


def test_official_padding_reproduces_the_official_subgraph() -> None:
    torch.manual_seed(1)
    sub = PolylineSubgraph(16, depth=3, key_bias=False)
    vectors, polyline = _polylines([3, 6, 1, 4], 16, seed=2)
    # scene 0: polylines 0, 1 padded to 6; scene 1: polylines 2, 3 padded to 4
    lengths = torch.bincount(polyline)
    pad = torch.tensor([6, 6, 4, 4])
    ours = sub(vectors, polyline, 4, pad)
    parts = list(vectors.split(lengths.tolist()))
    expect = torch.cat([_official_subgraph(sub, parts[:2]), _official_subgraph(sub, parts[2:])])
    assert torch.allclose(ours, expect, atol=1e-6)
    clean = sub(vectors, polyline, 4)
    assert not torch.allclose(clean[0], ours[0], atol=1e-3)  # padding changes the short one
    assert torch.allclose(clean[1], ours[1], atol=1e-5)  # the longest has no padding
