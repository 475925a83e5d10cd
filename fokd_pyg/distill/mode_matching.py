"""One-to-one pairing of student and teacher modes by trajectory distance.

Output KD's ``mode_matching="trajectory"`` option (:mod:`fokd_pyg.distill.output`): per
agent, the permutation of the teacher's ``K`` modes that pairs each student mode with a
teacher mode at the least summed distance.
"""

from __future__ import annotations

import functools
import itertools
import math

import torch
from torch import Tensor

__all__ = ["EXACT_MATCHING_MODES", "match_teacher_modes"]

#: Largest ``K`` matched exactly (all ``K!`` permutations); larger ``K`` greedily.
EXACT_MATCHING_MODES = 6


@functools.lru_cache(maxsize=8)
def _permutations(modes: int) -> Tensor:
    """All ``modes!`` permutations of ``range(modes)``, ``[modes!, modes]``, identity first."""
    return torch.tensor(list(itertools.permutations(range(modes))), dtype=torch.long)


def match_teacher_modes(student_loc: Tensor, teacher_loc: Tensor, valid: Tensor) -> Tensor:
    """One-to-one pairing of student and teacher modes by trajectory distance.

    The cost of pairing student mode ``k`` with teacher mode ``j`` is the mean L2
    distance between their locations over the agent's valid future steps (0 for an
    agent without any, which then keeps the index pairing). For ``K <=``
    :data:`EXACT_MATCHING_MODES` the permutation with the least total cost is found
    exactly; above, greedily (the cheapest remaining pair first).

    Args:
        student_loc: ``[N, K, T, 2]`` student means (used without gradient).
        teacher_loc: ``[N, K, T, 2]`` teacher means.
        valid: ``[N, T]`` bool valid future steps.

    Returns:
        ``perm [N, K]`` long: student mode ``k`` is paired with teacher mode ``perm[n, k]``.
    """
    if student_loc.shape != teacher_loc.shape or student_loc.dim() != 4:
        raise ValueError(
            f"student loc {list(student_loc.shape)} and teacher loc "
            f"{list(teacher_loc.shape)} must both be [N, K, T, 2]"
        )
    num, modes, steps = student_loc.shape[:3]
    if valid.shape != (num, steps):
        raise ValueError(f"valid has shape {list(valid.shape)}, expected [{num}, {steps}]")
    dist = (student_loc.detach().unsqueeze(2) - teacher_loc.detach().unsqueeze(1)).norm(dim=-1)
    weight = valid[:, None, None, :].to(dist.dtype)  # dist: [N, K_s, K_t, T]
    cost = (dist * weight).sum(-1) / weight.sum(-1).clamp(min=1.0)  # [N, K_s, K_t]
    if modes <= EXACT_MATCHING_MODES:
        perms = _permutations(modes).to(cost.device)
        rows = torch.arange(modes, device=cost.device)
        total = cost[:, rows, perms].sum(-1)  # [N, K!]; the identity comes first
        return perms[total.argmin(dim=1)]
    perm = torch.empty(num, modes, dtype=torch.long, device=cost.device)
    agents = torch.arange(num, device=cost.device)
    remaining = cost.clone()
    for _ in range(modes):
        flat = remaining.view(num, modes * modes).argmin(dim=1)
        student, teacher = flat // modes, flat % modes
        perm[agents, student] = teacher
        remaining[agents, student, :] = math.inf
        remaining[agents, :, teacher] = math.inf
    return perm
