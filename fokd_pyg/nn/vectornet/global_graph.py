"""VectorNet's global interaction graph with FOKD's equivalent-feature decomposition.

Every agent polyline is a query; its keys are all polylines of its scene (agents,
itself included, and map polylines). One **joint** softmax over those keys gives weights
``w`` (summing to one per query), and with values ``f_j = W_V p_j``::

    f_global = sum_a w_a f_a + sum_m w_m f_m
    f_e_a    = sum_a (w_a / W_a) f_a,   W_a = sum_a w_a      (equivalent agent feature)
    f_e_m    = sum_m (w_m / W_m) f_m,   W_m = sum_m w_m      (equivalent map feature)

so that ``f_global = W_a f_e_a + W_m f_e_m`` (FOKD appendix). A query without map keys
has ``W_m = 0`` and ``f_e_m = 0`` (no division by zero). Scores are
``q_i . k_j / sqrt(D)`` with ``q = W_Q p_i``, ``k = W_K p_j``: one head, one layer, as
in VectorNet's Argoverse model.

The mapless student has no map keys; instead every agent polyline enters the key set a
second time through its own key / value projections (``W_K'``, ``W_V'``), flagged as
"map". That second branch competes in the same joint softmax, and its normalised
aggregate ``f_e_m`` is the student's equivalent map feature: teacher and student have the
same decomposition, term by term.

:class:`JointSoftmaxAttention` is the :class:`~torch_geometric.nn.MessagePassing` part
(edges key -> query, :func:`torch_geometric.utils.softmax` over each query's incoming
edges, sums by scatter with an is-map mask); :class:`GlobalGraph` builds the edges and
the projections.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import softmax

__all__ = ["GlobalGraph", "GlobalGraphOutput", "JointSoftmaxAttention", "scene_edges"]


class GlobalGraphOutput(NamedTuple):
    """What the global graph computes (``N`` queries, ``S`` keys, ``E`` edges, width ``D``).

    Attributes:
        global_feature: ``[N, D]`` ``f_global``.
        agent_feature: ``[N, D]`` ``f_e_a``.
        map_feature: ``[N, D]`` ``f_e_m`` (zero where ``map_weight`` is 0).
        agent_weight: ``[N]`` ``W_a``.
        map_weight: ``[N]`` ``W_m`` (``W_a + W_m = 1``).
        weights: ``[E]`` attention weight of every edge.
        edge_index: ``[2, E]`` (key, query) pairs.
        is_map: ``[S]`` bool, keys of the map (or the student's second) branch.
        value: ``[S, D]`` values ``f_j``.
    """

    global_feature: Tensor
    agent_feature: Tensor
    map_feature: Tensor
    agent_weight: Tensor
    map_weight: Tensor
    weights: Tensor
    edge_index: Tensor
    is_map: Tensor
    value: Tensor


def scene_edges(src_batch: Tensor, dst_batch: Tensor) -> Tensor:
    """All pairs ``(src, dst)`` of nodes of two sets lying in the same scene.

    Args:
        src_batch: ``[S]`` scene of every source node (any order).
        dst_batch: ``[N]`` scene of every target node (any order).

    Returns:
        ``[2, E]`` long, ``E = sum_b s_b n_b``, grouped by target.
    """
    device = dst_batch.device
    if src_batch.numel() == 0 or dst_batch.numel() == 0:
        return torch.zeros(2, 0, dtype=torch.long, device=device)
    num_scenes = int(max(int(src_batch.max()), int(dst_batch.max()))) + 1
    order = torch.argsort(src_batch, stable=True)
    counts = torch.bincount(src_batch, minlength=num_scenes)
    starts = torch.cumsum(counts, 0) - counts
    per_dst = counts[dst_batch]  # [N] keys of each target's scene
    dst = torch.repeat_interleave(torch.arange(dst_batch.numel(), device=device), per_dst)
    first = torch.cumsum(per_dst, 0) - per_dst
    offset = torch.arange(dst.numel(), device=device) - first[dst]
    src = order[starts[dst_batch[dst]] + offset]
    return torch.stack((src, dst))


class JointSoftmaxAttention(MessagePassing):
    """Single-head attention with one softmax over agent and map keys, and its split.

    Messages ``w_ij f_j`` are summed three times: over all keys, over agent keys and
    over map keys; the weights themselves are summed per branch.
    """

    def __init__(self, score_scale: float | None = None) -> None:
        super().__init__(aggr="add", node_dim=0)
        self.score_scale = score_scale
        self._weights: Tensor | None = None

    def forward(
        self, query: Tensor, key: Tensor, value: Tensor, is_map: Tensor, edge_index: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Attend.

        Args:
            query: ``[N, D]`` queries.
            key: ``[S, D]`` keys.
            value: ``[S, D]`` values.
            is_map: ``[S]`` bool, key belongs to the map branch.
            edge_index: ``[2, E]`` (key, query) pairs.

        Returns:
            ``(f_global, sum_a w_a f_a, sum_m w_m f_m)`` each ``[N, D]``,
            ``W_a [N]``, ``W_m [N]`` and the edge weights ``[E]``.
        """
        dim = value.shape[-1]
        flag = is_map.to(value.dtype).unsqueeze(-1)  # [S, 1]
        out = self.propagate(
            edge_index,
            query=query,
            key=key,
            value=value,
            flag=flag,
            size=(key.shape[0], query.shape[0]),
        )
        weights, self._weights = self._weights, None
        assert weights is not None
        total, agent_sum, map_sum = out[:, :dim], out[:, dim : 2 * dim], out[:, 2 * dim : 3 * dim]
        return total, agent_sum, map_sum, out[:, 3 * dim], out[:, 3 * dim + 1], weights

    def message(
        self,
        query_i: Tensor,
        key_j: Tensor,
        value_j: Tensor,
        flag_j: Tensor,
        index: Tensor,
        ptr: Tensor | None,
        size_i: int | None,
    ) -> Tensor:
        """``[E, 3 D + 2]``: ``w f``, ``w f`` of agent keys, of map keys, ``w`` per branch."""
        scale = self.score_scale
        if scale is None:
            scale = 1.0 / math.sqrt(query_i.shape[-1])
        score = (query_i * key_j).sum(-1) * scale
        weights = softmax(score, index, ptr, size_i)  # [E]
        self._weights = weights
        w = weights.unsqueeze(-1)
        msg = w * value_j
        return torch.cat(
            [msg, msg * (1.0 - flag_j), msg * flag_j, w * (1.0 - flag_j), w * flag_j], -1
        )


class GlobalGraph(nn.Module):
    """Global interaction graph over polyline features (see the module docstring).

    Args:
        in_dim: Polyline feature size ``C``.
        dim: Query / key / value width ``D``.
        second_branch: Mapless student: agent polylines also enter as "map" keys through
            their own key / value projections; the map input must then be None.
    """

    def __init__(
        self, in_dim: int, dim: int, second_branch: bool = False, score_scale: float | None = None
    ) -> None:
        super().__init__()
        self.lin_q = nn.Linear(in_dim, dim)
        self.lin_k = nn.Linear(in_dim, dim)
        self.lin_v = nn.Linear(in_dim, dim)
        self.second_branch = second_branch
        if second_branch:
            self.lin_k_agent_map = nn.Linear(in_dim, dim)
            self.lin_v_agent_map = nn.Linear(in_dim, dim)
        self.attention = JointSoftmaxAttention(score_scale)

    def forward(
        self,
        agent: Tensor,
        agent_batch: Tensor,
        map_polylines: Tensor | None = None,
        map_batch: Tensor | None = None,
    ) -> GlobalGraphOutput:
        """Attend from every agent to every polyline of its scene.

        Args:
            agent: ``[N, C]`` agent polyline features (the queries; also keys).
            agent_batch: ``[N]`` scene of every agent.
            map_polylines: ``[M, C]`` map polyline features (teacher), or None.
            map_batch: ``[M]`` scene of every map polyline.
        """
        keys, values, batches = [self.lin_k(agent)], [self.lin_v(agent)], [agent_batch]
        if self.second_branch:
            if map_polylines is not None:
                raise ValueError("the mapless global graph takes no map polylines")
            keys.append(self.lin_k_agent_map(agent))
            values.append(self.lin_v_agent_map(agent))
            batches.append(agent_batch)
        elif map_polylines is not None:
            if map_batch is None:
                raise ValueError("map_batch is required with map_polylines")
            keys.append(self.lin_k(map_polylines))
            values.append(self.lin_v(map_polylines))
            batches.append(map_batch)
        edges, is_map, offset = [], [], 0
        for branch, batch in enumerate(batches):
            pairs = scene_edges(batch, agent_batch)
            pairs[0] += offset
            edges.append(pairs)
            is_map.append(torch.full_like(batch, branch > 0, dtype=torch.bool))
            offset += batch.numel()
        edge_index = torch.cat(edges, 1)
        key, value, map_mask = torch.cat(keys), torch.cat(values), torch.cat(is_map)
        total, agent_sum, map_sum, w_agent, w_map, weights = self.attention(
            self.lin_q(agent), key, value, map_mask, edge_index
        )
        tiny = torch.finfo(value.dtype).tiny
        return GlobalGraphOutput(
            global_feature=total,
            agent_feature=agent_sum / w_agent.clamp_min(tiny).unsqueeze(-1),
            map_feature=map_sum / w_map.clamp_min(tiny).unsqueeze(-1),
            agent_weight=w_agent,
            map_weight=w_map,
            weights=weights,
            edge_index=edge_index,
            is_map=map_mask,
            value=value,
        )
