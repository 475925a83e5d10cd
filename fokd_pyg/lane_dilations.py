"""Dilated lane relations: the sparsity patterns of the powers of a lane graph's
successor matrix, for LaneGCN's lane convolution.

With ``S`` the successor matrix of a scene's lane segments (``S[a, b] = 1`` when ``b``
follows ``a``), :func:`dilated_relations` gives the pairs of ``S, S^2, S^4, ...,
S^(2^(n - 1))`` by repeated squaring. Graph building can store the powers above the
first with each graph (``build_graph(..., lane_dilations=n)``, edge types
:func:`dilated_successor_types`), so that a model reads them instead of computing them
every forward; a batch's block-diagonal ``S`` has its scenes' powers, so the stored
edges, collated by PyG, are what the model would compute on the batch.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["coalesce", "dilated_relations", "dilated_successor_types"]


def dilated_successor_types(num_scales: int) -> list[tuple[str, str, str]]:
    """Edge types of the stored powers ``S^2 .. S^(2^(num_scales - 1))``:
    ``('lane', 'successor_2', 'lane')``, ``('lane', 'successor_4', 'lane')``, ..."""
    return [("lane", f"successor_{2**k}", "lane") for k in range(1, num_scales)]


def coalesce(edge_index: Tensor, num_nodes: int) -> Tensor:
    """Unique ``[2, E]`` pairs, sorted by source then target."""
    size = max(num_nodes, 1)
    keys = torch.unique(edge_index[0] * size + edge_index[1])
    return torch.stack([keys // size, keys % size])


def _square(edge_index: Tensor, num_nodes: int) -> Tensor:
    """Pairs ``(a, c)`` with a path ``a -> b -> c`` in the coalesced ``edge_index``."""
    src, dst = edge_index
    degree = torch.bincount(src, minlength=num_nodes)
    start = torch.cumsum(degree, 0) - degree  # first edge out of each node (sorted by src)
    reps = degree[dst]  # edges leaving the end of each edge
    total = int(reps.sum())
    first = src.repeat_interleave(reps, output_size=total)
    base = start[dst].repeat_interleave(reps, output_size=total)
    offset = torch.arange(total, device=src.device)
    offset = offset - (torch.cumsum(reps, 0) - reps).repeat_interleave(reps, output_size=total)
    return coalesce(torch.stack([first, dst[base + offset]]), num_nodes)


def dilated_relations(edge_index: Tensor, num_nodes: int, num_scales: int) -> list[Tensor]:
    """The sparsity patterns of ``A, A^2, A^4, ..., A^(2^(num_scales - 1))``.

    Args:
        edge_index: ``[2, E]`` pairs ``(a, b)`` with ``A[a, b] = 1`` (duplicates allowed).
        num_nodes: Size of ``A``.
        num_scales: How many powers.

    Returns:
        ``num_scales`` tensors ``[2, E_k]``: the pairs ``(a, c)`` where ``A^(2^k)[a, c] != 0``
        (a path of exactly ``2^k`` edges from ``a`` to ``c``), unique, sorted by ``a`` then
        ``c``. A block-diagonal ``A`` (a batch of scenes) gives the scenes' powers.
    """
    out = [coalesce(edge_index, num_nodes)]
    for _ in range(1, num_scales):
        out.append(_square(out[-1], num_nodes))
    return out
