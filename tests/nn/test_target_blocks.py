"""Tests for fokd_pyg/nn/target_blocks.py: edges grouped by target into padded blocks."""

from __future__ import annotations

import pytest
import torch
from torch_geometric.utils import softmax

from fokd_pyg.nn.target_blocks import block_softmax, block_sum, target_blocks


def test_layout_by_hand() -> None:
    # Targets of edges 0..4: 2, 0, 2, 2, 0 -> degrees [2, 0, 3, 0] over 4 targets.
    edge_index = torch.tensor([[10, 11, 12, 13, 14], [2, 0, 2, 2, 0]])
    blocks = target_blocks(edge_index, 4, size=2)
    assert blocks.target.tolist() == [0, 2, 2]  # ceil(2/2) + ceil(3/2) blocks
    assert blocks.edge.tolist() == [1, 4, 0, 2, 3, 3]  # target order, padding repeats
    assert blocks.valid.tolist() == [True, True, True, True, True, False]
    assert blocks.edge_index.tolist() == [[11, 14, 10, 12, 13, 13], [0, 0, 2, 2, 2, 2]]
    assert blocks.num_blocks == 3
    assert blocks.slots(slice(1, 3)) == slice(2, 6)


@pytest.mark.parametrize("size", [1, 4, 16])
def test_every_edge_once_blocks_of_one_target_little_padding(size: int) -> None:
    gen = torch.Generator().manual_seed(size)
    num = 30
    dst = torch.randint(0, num, (500,), generator=gen)
    dst[dst == 7] = 8  # a target without edges
    edge_index = torch.stack((torch.randint(0, 99, (500,), generator=gen), dst))
    blocks = target_blocks(edge_index, num, size)
    assert sorted(blocks.edge[blocks.valid].tolist()) == list(range(500))
    slot_target = blocks.edge_index[1].view(-1, size)
    assert torch.equal(slot_target, blocks.target.unsqueeze(1).expand(-1, size))
    assert torch.equal(blocks.edge_index, edge_index[:, blocks.edge])
    assert 7 not in blocks.target.tolist()
    padding = torch.bincount(blocks.edge_index[1][~blocks.valid], minlength=num)
    assert int(padding.max()) < size
    # Within a target, the slots keep the edges' order.
    for target in (0, 8, 29):
        edges = blocks.edge[blocks.valid & (blocks.edge_index[1] == target)]
        assert torch.equal(edges, (dst == target).nonzero().flatten())


def test_no_edges_and_parts() -> None:
    empty = target_blocks(torch.zeros(2, 0, dtype=torch.long), 5, 4)
    assert empty.num_blocks == 0 and empty.edge.numel() == 0
    assert empty.parts(8) == [slice(0, 0)]
    blocks = target_blocks(torch.tensor([[0] * 9, [0] * 9]), 1, 2)  # 5 blocks
    assert blocks.parts(4) == [slice(0, 2), slice(2, 4), slice(4, 5)]
    assert blocks.parts(1) == [slice(i, i + 1) for i in range(5)]  # at least one block
    assert blocks.parts(100) == [slice(0, 5)]


def test_bad_size_and_targets_are_refused() -> None:
    edge_index = torch.tensor([[0, 1], [0, 3]])
    with pytest.raises(ValueError, match="block size"):
        target_blocks(edge_index, 4, 0)
    with pytest.raises(ValueError, match=r"edge targets must lie in \[0, 3\)"):
        target_blocks(edge_index, 3, 2)


def test_block_softmax_and_sum_equal_the_per_slot_scatter_versions() -> None:
    gen = torch.Generator().manual_seed(0)
    dst = torch.randint(0, 9, (70,), generator=gen)
    dst[dst == 4] = 5  # a target without slots: zero sum
    blocks = target_blocks(torch.stack((dst, dst)), 9, size=4)
    score = torch.randn(blocks.edge.numel(), 3, generator=gen, dtype=torch.float64)
    score = score.masked_fill(~blocks.valid.unsqueeze(-1), float("-inf"))
    score.requires_grad_(True)
    target = blocks.edge_index[1]
    expected = softmax(score, target, num_nodes=9)
    alpha = block_softmax(score, blocks, 9)
    assert torch.allclose(alpha, expected, atol=1e-12)
    assert torch.all(alpha[~blocks.valid] == 0)
    weight = torch.randn(alpha.shape, generator=gen, dtype=torch.float64)
    (g_expected,) = torch.autograd.grad((expected * weight).sum(), score)
    (g_alpha,) = torch.autograd.grad((alpha * weight).sum(), score)
    assert torch.allclose(g_alpha, g_expected, atol=1e-12)
    summed = block_sum(alpha, blocks, 9)
    zeros = torch.zeros(9, 3, dtype=torch.float64)
    assert torch.allclose(summed, zeros.index_add(0, target, alpha))
    assert torch.allclose(summed[dst.unique()], torch.ones_like(summed[dst.unique()]))
    assert torch.all(summed[4] == 0)
