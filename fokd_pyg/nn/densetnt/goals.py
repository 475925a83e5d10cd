"""DenseTNT's candidate goals: sparse goals on the lanes, dense goals on a 1 m grid.

* :func:`sparse_goals`: every lane centreline point (a point shared by lanes counted
  once, to the centimetre) plus, per lane, its subdivision: with ``a`` the lane's mean
  point spacing and ``n`` the smallest integer with ``a / n <= 1`` m, the points at
  ``k / n`` (``k = 1 .. n - 1``) of every segment;
* :func:`dense_grid`: the integer grid points within two cells (a ``5 x 5`` block at
  1 m) of the rounded goals (half-to-even, as Python's ``round``), each once, in the
  order the goals reach them; the dense goals of DenseTNT are this grid followed by the
  sparse goals it came from;
* :func:`nucleus`: the smallest set of most probable lanes whose probability exceeds
  ``0.95``.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["dense_grid", "nucleus", "row_keys", "sparse_goals", "unique_first"]


def row_keys(keys: Tensor) -> Tensor | None:
    """One long ``[M]`` per row of ``keys [M, C]`` (long), equal exactly where the rows are
    equal: the columns, offset by their minima, as digits of a mixed-radix number; None
    when that number could overflow int64.

    ``torch.unique(dim=0)`` is a row-by-row sort on the CPU (hundreds of thousands of
    small tensor ops for a batch's goals); a 1-D key sorts as one tensor.
    """
    low, high = keys.min(0).values, keys.max(0).values
    spans = (high - low + 1).tolist()
    stride, strides = 1, []
    for span in reversed(spans):
        strides.append(stride)
        stride *= span
    if stride >= 2**62:
        return None
    factors = torch.tensor(strides[::-1], dtype=torch.long, device=keys.device)
    return ((keys - low) * factors).sum(1)


def unique_first(keys: Tensor) -> Tensor:
    """Indices ``[U]`` of the first occurrence of every distinct row of ``keys [M, C]``
    (long), in order of first occurrence."""
    if keys.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=keys.device)
    flat = row_keys(keys)
    if flat is None:
        _, inverse = torch.unique(keys, dim=0, return_inverse=True)
    else:
        _, inverse = torch.unique(flat, return_inverse=True)
    index = torch.arange(keys.shape[0], device=keys.device)
    first = torch.full((int(inverse.max()) + 1,), keys.shape[0], device=keys.device)
    first = first.scatter_reduce(0, inverse, index, "amin")
    return torch.sort(first).values


def sparse_goals(
    points: Tensor, point_mask: Tensor, batch: Tensor, spacing: float = 1.0
) -> tuple[Tensor, Tensor]:
    """Sparse goals of every scene (module docstring).

    Args:
        points: ``[P, S, 2]`` centreline points of every lane polyline.
        point_mask: ``[P, S]`` bool real points (a prefix of each row, at least two).
        batch: ``[P]`` long scene of every polyline.
        spacing: Largest subdivision spacing (1 m).

    Returns:
        ``goals [G, 2]`` and their scenes ``[G]``, grouped by scene: per scene, the
        distinct centreline points in lane order, then the subdivision points.
    """
    device = points.device
    flat, owner = points[point_mask], batch.unsqueeze(1).expand_as(point_mask)[point_mask]
    cm = torch.round(flat * 100.0).long()
    first = unique_first(torch.cat([owner.unsqueeze(1), cm], 1))
    lane_points, lane_scene = flat[first], owner[first]

    seg_mask = point_mask[:, 1:] & point_mask[:, :-1]  # [P, S - 1]
    seg = points[:, 1:] - points[:, :-1]
    length = seg.norm(dim=-1) * seg_mask
    count = seg_mask.sum(-1).clamp_min(1)
    mean = length.sum(-1) / count  # [P]
    divide = torch.ceil(mean / spacing).clamp_min(1)  # [P]
    divide = torch.where(mean / divide > spacing, divide + 1, divide).long()
    per_seg = (divide - 1).unsqueeze(1).expand_as(seg_mask)[seg_mask]  # [E]
    seg_start, seg_vec = points[:, :-1][seg_mask], seg[seg_mask]
    seg_div = divide.unsqueeze(1).expand_as(seg_mask)[seg_mask]
    seg_scene = batch.unsqueeze(1).expand_as(seg_mask)[seg_mask]
    which = torch.repeat_interleave(torch.arange(per_seg.numel(), device=device), per_seg)
    first_k = torch.cumsum(per_seg, 0) - per_seg
    k = torch.arange(which.numel(), device=device) - first_k[which] + 1
    ratio = (k.to(points.dtype) / seg_div[which].to(points.dtype)).unsqueeze(-1)
    sub_points, sub_scene = seg_start[which] + ratio * seg_vec[which], seg_scene[which]

    goals = torch.cat([lane_points, sub_points])
    scene = torch.cat([lane_scene, sub_scene])
    order = torch.argsort(scene, stable=True)
    return goals[order], scene[order]


def dense_grid(goals: Tensor, radius: int = 2) -> Tensor:
    """Integer grid points ``[M, 2]`` within ``radius`` cells of the rounded ``goals [G, 2]``.

    Every point appears once, in the order the goals (then the offsets, x-major) reach it.
    """
    offsets = torch.arange(-radius, radius + 1, device=goals.device)
    grid_offsets = torch.cartesian_prod(offsets, offsets)  # [(2r+1)^2, 2]
    cells = (torch.round(goals).long().unsqueeze(1) + grid_offsets).reshape(-1, 2)
    return cells[unique_first(cells)].to(goals.dtype)


def nucleus(log_prob: Tensor, threshold: float = 0.95) -> Tensor:
    """Indices of the most probable entries until their probability exceeds ``threshold``.

    Args:
        log_prob: ``[L]`` log-probabilities (one distribution).
        threshold: Cumulative probability to exceed.

    Returns:
        ``[k]`` long, most probable first (all entries when the total never exceeds it).
    """
    order = torch.argsort(log_prob, descending=True, stable=True)
    total = torch.cumsum(log_prob[order].exp(), 0)
    over = (total > threshold).nonzero()
    k = int(over[0]) + 1 if over.numel() else order.numel()
    return order[:k]
