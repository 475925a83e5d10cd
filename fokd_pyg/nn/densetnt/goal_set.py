"""DenseTNT's goal-set selection: ``K`` goals chosen by stochastic optimisation of the
expected minFDE or miss rate under the predicted goal heat map.

**Objective** (:func:`goal_set_value`). Every scored goal ``g`` with probability
``p_g >= 0.001`` stands for its 1 m cell, sampled on a regular ``c x c`` sub-grid
(``c = 9, 6, 3`` for ``int(1000 p_g) > 10, > 5``, else: ``cnt_sample = 9``). For a set
``Y`` of ``K`` points the value is::

    V(Y) = sum_g p_g mean_{x in cell(g)} [(1 - r) min_k |x - y_k| + r * 10 * (min_k |x - y_k| > 2)]

``r = 1`` (``miss_ratio``): ten times the expected miss rate; ``r = 0``: the expected
minFDE.

**Search** (:func:`optimise_goal_sets`). ``R`` restarts (8) each start from ``K`` goals
drawn at random among the kept ones; every step moves each point with probability 0.3
by ``U(-lr, lr)`` per axis (at least one point moves), with ``lr = exp(-2 s / S)`` at
step ``s`` of ``S``; a move is kept when it lowers ``V``, or with probability 0.01; the
best set seen over all restarts wins. The official search runs for a time budget
(0.1 s); here it runs a fixed number of steps from a seeded generator (reproducible), for
all agents of a batch at once. Points come back sorted by their hit mass ``P(|x - y_k| <=
2)``, which is also their confidence.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "MISS_ERROR",
    "MISS_THRESHOLD",
    "cell_samples",
    "goal_set_value",
    "hit_mass",
    "optimise_goal_sets",
]

#: The error a miss counts in the miss-rate objective (the official constant).
MISS_ERROR = 10.0
#: Distance within which a goal is a hit (Argoverse's miss rate: 2 m).
MISS_THRESHOLD = 2.0


def cell_samples(
    goals: Tensor, probs: Tensor, cnt_sample: int = 9, threshold: float = 1e-3
) -> tuple[Tensor, Tensor]:
    """Sample points of every kept goal's 1 m cell and their weights.

    Args:
        goals: ``[G, 2]`` goals.
        probs: ``[G]`` their probabilities.
        cnt_sample: Square of the sub-grid side of a low-probability cell.
        threshold: Goals below this probability are dropped (the most probable goal is
            kept when all are below).

    Returns:
        ``points [S, 2]`` and ``weights [S]`` (``p_g / c^2`` each).
    """
    side = math.isqrt(cnt_sample)
    if side * side != cnt_sample:
        raise ValueError(f"cnt_sample must be a square, got {cnt_sample}")
    keep = probs >= threshold
    if not bool(keep.any()) and probs.numel():
        keep = torch.zeros_like(keep)
        keep[probs.argmax()] = True
    goals, probs = goals[keep], probs[keep]
    thousandths = torch.floor(probs * 1000.0)
    cnt = torch.where(thousandths > 10, 3 * side, torch.where(thousandths > 5, 2 * side, side))
    points, weights = [], []
    for c in torch.unique(cnt).tolist():
        rows = cnt == c
        stride = 1.0 / c
        offsets = torch.arange(c, dtype=goals.dtype, device=goals.device) * stride
        offsets = offsets - 0.5 + stride / 2.0
        sub = torch.cartesian_prod(offsets, offsets)  # [c^2, 2]
        points.append((goals[rows].unsqueeze(1) + sub).reshape(-1, 2))
        weights.append((probs[rows] / (c * c)).repeat_interleave(c * c))
    if not points:
        return goals.new_zeros(0, 2), probs.new_zeros(0)
    return torch.cat(points), torch.cat(weights)


def _min_distance(selected: Tensor, points: Tensor) -> Tensor:
    """``[..., S]`` distance from each sample ``points [..., S, 2]`` to the nearest of
    ``selected [..., K, 2]`` (leading dimensions broadcast)."""
    return torch.cdist(points, selected).amin(dim=-1)


def goal_set_value(
    selected: Tensor, points: Tensor, weights: Tensor, miss_ratio: float = 1.0
) -> Tensor:
    """``V(Y)`` (module docstring) of point sets ``selected [..., K, 2]`` on samples
    ``points [..., S, 2]`` with weights ``[..., S]``: ``[...]``."""
    dist = _min_distance(selected, points)
    error = (1.0 - miss_ratio) * dist + miss_ratio * MISS_ERROR * (dist > MISS_THRESHOLD)
    return (error * weights).sum(-1)


def hit_mass(selected: Tensor, points: Tensor, weights: Tensor) -> Tensor:
    """``[..., K]`` heat-map mass within 2 m of each point of ``selected [..., K, 2]``."""
    close = torch.cdist(points, selected) <= MISS_THRESHOLD  # [..., S, K]
    return (close * weights.unsqueeze(-1)).sum(-2)


def optimise_goal_sets(
    points: Tensor,
    weights: Tensor,
    candidates: Tensor,
    candidate_mask: Tensor,
    num_modes: int = 6,
    miss_ratio: float = 1.0,
    num_steps: int = 1000,
    restarts: int = 8,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Optimise ``K`` goals for ``A`` agents at once (module docstring).

    Args:
        points: ``[A, S, 2]`` cell samples (padded).
        weights: ``[A, S]`` their weights (zero on padding).
        candidates: ``[A, C, 2]`` the kept goals, where the restarts start (padded).
        candidate_mask: ``[A, C]`` bool real candidates (at least one per agent).
        num_modes: ``K``.
        miss_ratio: ``r`` of the objective.
        num_steps: Steps of every restart.
        restarts: ``R``.
        generator: Random generator (CPU) of the search.

    Returns:
        ``goals [A, K, 2]`` sorted by hit mass, ``hit [A, K]`` and the value ``[A]``.
    """
    num, device, dtype = points.shape[0], points.device, points.dtype
    if num == 0:
        empty = points.new_zeros(0, num_modes, 2)
        return empty, points.new_zeros(0, num_modes), points.new_zeros(0)

    def rand(*shape: int) -> Tensor:
        return torch.rand(shape, generator=generator, dtype=dtype).to(device)

    count = candidate_mask.sum(-1).clamp_min(1)  # [A]
    pick = (rand(num, restarts, num_modes) * count[:, None, None]).long()
    pick = pick.clamp_max(count[:, None, None] - 1)
    rows = torch.arange(num, device=device)[:, None, None]
    current = candidates[rows, pick]  # [A, R, K, 2]
    pts, w = points.unsqueeze(1), weights.unsqueeze(1)  # [A, 1, S, 2], [A, 1, S]
    value = goal_set_value(current, pts, w, miss_ratio)  # [A, R]
    best, best_value = current.clone(), value.clone()
    for step in range(num_steps):
        lr = math.exp(-2.0 * step / num_steps)
        move = rand(num, restarts, num_modes) < 0.3
        forced = (rand(num, restarts) * num_modes).long().clamp_max(num_modes - 1)
        none = ~move.any(-1, keepdim=True)
        move = move | (none & torch.nn.functional.one_hot(forced, num_modes).bool())
        step_size = (rand(num, restarts, num_modes, 2) * 2.0 - 1.0) * lr
        proposal = current + step_size * move.unsqueeze(-1)
        new_value = goal_set_value(proposal, pts, w, miss_ratio)
        accept = (new_value < value) | (rand(num, restarts) < 0.01)
        current = torch.where(accept[..., None, None], proposal, current)
        value = torch.where(accept, new_value, value)
        better = value < best_value
        best = torch.where(better[..., None, None], current, best)
        best_value = torch.where(better, value, best_value)
    winner = best_value.argmin(-1)  # [A]
    goals = best[torch.arange(num, device=device), winner]  # [A, K, 2]
    hit = hit_mass(goals, points, weights)  # [A, K]
    order = torch.argsort(hit, dim=-1, descending=True, stable=True)
    goals = goals.gather(1, order.unsqueeze(-1).expand_as(goals))
    return goals, hit.gather(1, order), best_value.amin(-1)
