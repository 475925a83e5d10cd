"""Edges grouped by target node into fixed-size blocks: the layout of blocked attention.

Every target's incoming edges are laid out consecutively in *slots* and padded to a
multiple of ``B`` (the block size); block ``b`` holds slots ``b * B .. b * B + B - 1``,
all of one target. Attention over a target's edges then works block by block with
batched matrix products (``[blocks, B, D] x [blocks, D, H]``) and per-target terms
broadcast over a block, instead of per-edge rows (see
:func:`fokd_pyg.nn.hivt.blocked_attention.blocked_attention`). A padding slot
holds one of its target's real edges, so that whatever is computed for it is finite,
and is masked out of the attention (``valid`` False). Targets without edges have no
blocks.

With ``d_i`` edges into target ``i`` there are ``sum_i ceil(d_i / B)`` blocks, so the
padding costs fewer than ``B`` slots per target: about 2.5 % of the agent-lane edges of
Argoverse 1 batches at ``B = 16`` (some 300 lane segments per agent).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["TargetBlocks", "block_softmax", "block_sum", "target_blocks"]


@dataclass(frozen=True)
class TargetBlocks:
    """Slots of edges grouped by target (module docstring).

    Attributes:
        size: Slots per block ``B``.
        edge: ``[S]`` long, the edge each slot holds (``S = num_blocks * B``).
        valid: ``[S]`` bool, False on padding slots.
        target: ``[num_blocks]`` long, the target node of each block.
        edge_index: ``[2, S]`` (source, target) of each slot's edge.
    """

    size: int
    edge: Tensor
    valid: Tensor
    target: Tensor
    edge_index: Tensor

    @property
    def num_blocks(self) -> int:
        return self.target.shape[0]

    def parts(self, max_slots: int) -> list[slice]:
        """Consecutive slices of blocks with at most ``max_slots`` slots each (at least
        one block per slice), covering every block."""
        per = max(1, max_slots // self.size)
        total = self.num_blocks
        if total <= per:
            return [slice(0, total)]
        return [slice(i, min(i + per, total)) for i in range(0, total, per)]

    def slots(self, part: slice) -> slice:
        """The slots of the blocks ``part``."""
        return slice(part.start * self.size, part.stop * self.size)


def target_blocks(edge_index: Tensor, num_targets: int, size: int) -> TargetBlocks:
    """Group the edges ``edge_index [2, E]`` by target into blocks of ``size`` slots.

    Edges keep their relative order within a target. The targets must lie in
    ``[0, num_targets)``.
    """
    if size < 1:
        raise ValueError(f"block size must be positive, got {size}")
    device = edge_index.device
    dst = edge_index[1]
    if dst.numel():
        low, high = torch.stack(torch.aminmax(dst)).tolist()  # one read of the device
        if low < 0 or high >= num_targets:
            raise ValueError(f"edge targets must lie in [0, {num_targets}), got [{low}, {high}]")
    order = torch.argsort(dst, stable=True)
    degree = torch.bincount(dst, minlength=num_targets)
    blocks = (degree + size - 1) // size
    target = torch.repeat_interleave(torch.arange(num_targets, device=device), blocks)
    first_block = torch.cumsum(blocks, 0) - blocks
    first_edge = torch.cumsum(degree, 0) - degree
    slot = torch.arange(target.numel() * size, device=device)
    slot_target = target.repeat_interleave(size)
    rank = slot - first_block[slot_target] * size  # position in the target's edge list
    valid = rank < degree[slot_target]
    edge = order[first_edge[slot_target] + torch.minimum(rank, degree[slot_target] - 1)]
    return TargetBlocks(size, edge, valid, target, edge_index[:, edge])


def block_sum(values: Tensor, blocks: TargetBlocks, num_targets: int) -> Tensor:
    """Sum of per-slot ``values [S, ...]`` over each target's slots: ``[num_targets, ...]``
    (a dense sum over every block's slots, then a scatter of the block sums)."""
    per_block = values.view(blocks.num_blocks, blocks.size, *values.shape[1:]).sum(dim=1)
    out = per_block.new_zeros(num_targets, *values.shape[1:])
    return out.index_add(0, blocks.target, per_block)


def block_softmax(score: Tensor, blocks: TargetBlocks, num_targets: int) -> Tensor:
    """Softmax of ``score [S, H]`` over each target's slots, ``[S, H]``.

    The same function as :func:`torch_geometric.utils.softmax` over the slots' targets
    (padding slots must hold ``-inf`` and get weight 0), with the reductions done densely
    per block and only the per-block maxima and sums scattered: ``S / B`` rows instead
    of ``S``. As there, the maximum that is subtracted carries no gradient.
    """
    heads = score.shape[-1]
    per_block = score.view(blocks.num_blocks, blocks.size, heads)
    block_max = per_block.detach().amax(dim=1)  # [nb, H]; every block has a real slot
    index = blocks.target.unsqueeze(-1).expand(-1, heads)
    top = block_max.new_full((num_targets, heads), float("-inf"))
    top = top.scatter_reduce(0, index, block_max, "amax")
    exp = (per_block - top.index_select(0, blocks.target).unsqueeze(1)).exp()
    total = block_sum(exp.view_as(score), blocks, num_targets)
    return (exp / total.index_select(0, blocks.target).unsqueeze(1)).view_as(score)
