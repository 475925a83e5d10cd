"""Agent-agent edges HiVT builds inside the model, vectorised over scenes and steps.

All ordered pairs of distinct agents of one scene are enumerated once
(:func:`scene_pairs`); the per-step agent-agent edges (:func:`agent_step_edges`) and the
global-interaction edges (:func:`current_pairs`) are masks over that one pair set. No
Python loop runs over scenes or time steps.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["agent_step_edges", "current_pairs", "scene_pairs"]


def scene_pairs(batch: Tensor) -> Tensor:
    """All ordered pairs ``(src, dst)``, ``src != dst``, of agents in the same scene.

    Args:
        batch: ``[N]`` scene index of every agent (any order).

    Returns:
        ``[2, P]`` long, ``P = sum_b n_b (n_b - 1)``.
    """
    num = batch.numel()
    if num == 0:
        return torch.zeros(2, 0, dtype=torch.long, device=batch.device)
    order = torch.argsort(batch, stable=True)
    sorted_batch = batch[order]
    counts = torch.bincount(sorted_batch)
    starts = torch.cumsum(counts, 0) - counts
    per_node = counts[sorted_batch]  # [N] size of each node's scene
    dst = torch.repeat_interleave(torch.arange(num, device=batch.device), per_node)
    first = torch.cumsum(per_node, 0) - per_node
    offset = torch.arange(dst.numel(), device=batch.device) - torch.repeat_interleave(
        first, per_node
    )
    src = starts[sorted_batch][dst] + offset
    keep = src != dst
    return torch.stack((order[src[keep]], order[dst[keep]]))


def agent_step_edges(
    pairs: Tensor, pos: Tensor, observed: Tensor, radius: float
) -> tuple[Tensor, Tensor, Tensor]:
    """Agent-agent edges of every observed step, over ``T * N`` agent-step nodes.

    Node ``t * N + i`` is agent ``i`` at step ``t``. An edge ``(j, i)`` exists at step
    ``t`` when both agents are observed at ``t`` and ``|pos_j(t) - pos_i(t)| < radius``.

    Args:
        pairs: ``[2, P]`` candidate ``(src, dst)`` agent pairs (:func:`scene_pairs`).
        pos: ``[N, T, 2]`` positions.
        observed: ``[N, T]`` bool.
        radius: Strict distance cut.

    Returns:
        ``edge_index [2, E]`` over agent-step nodes, ``rel [E, 2]`` = ``pos_j(t) - pos_i(t)``
        (scene frame) and ``dst_agent [E]`` the target agent ``i`` of every edge.
    """
    num = pos.shape[0]
    src, dst = pairs
    rel = pos[src] - pos[dst]  # [P, T, 2]
    mask = observed[src] & observed[dst] & (torch.linalg.vector_norm(rel, dim=-1) < radius)
    pair_id, step = mask.nonzero(as_tuple=True)
    src_agent, dst_agent = src[pair_id], dst[pair_id]
    edge_index = torch.stack((step * num + src_agent, step * num + dst_agent))
    return edge_index, rel[pair_id, step], dst_agent


def current_pairs(pairs: Tensor, observed_now: Tensor) -> Tensor:
    """The pairs ``[2, P']`` whose two agents are both observed now (``observed_now [N]``)."""
    keep = observed_now[pairs[0]] & observed_now[pairs[1]]
    return pairs[:, keep]
