"""DenseTNT's decoder for one target agent: lane scoring, goal scoring, completion.

With ``a [D]`` the agent's global-graph feature and ``C [E, D]`` the polyline features
of its scene before the global graph (agents and lanes after the A2L fusion):

* **lane scoring** (:meth:`GoalDecoder.lane_log_prob`): every lane ``l`` (its subgraph
  feature) attends to ``C``; ``score_l = head([a, l, attn])``, log-softmax over lanes;
* **goal scoring** (:meth:`GoalDecoder.goal_log_prob`): every goal ``g`` is encoded
  with the agent (:class:`~fokd_pyg.nn.densetnt.layers.PointSubGraph`), attends to ``C``
  and, with the same attention, to the selected lanes; ``score_g = head([a, g, attn_C,
  attn_lanes])``, log-softmax over the goals given;
* **completion** (:meth:`GoalDecoder.complete`): a goal is embedded by a 3-layer MLP,
  attends to ``C`` and ``head([a, goal, attn])`` regresses the ``T`` positions.

Module names follow the official ones (``stage_one_*``, ``goals_2D_*``,
``complete_traj_*``). In training the official code detaches the completion's inputs
(agent feature, context and the goal embedding: the goal MLP receives no gradient);
:meth:`GoalDecoder.complete` does so with ``detach=True``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.nn.densetnt.layers import DenseAttention, PointSubGraph, ResCatHead, mlp

__all__ = ["GoalDecoder"]


class GoalDecoder(nn.Module):
    """Lane scoring, goal scoring and trajectory completion (module docstring).

    Args:
        dim: Feature width ``D``.
        future_steps: ``T``.
    """

    def __init__(self, dim: int = 128, future_steps: int = 30) -> None:
        super().__init__()
        self.future_steps = future_steps
        self.stage_one_cross_attention = DenseAttention(dim)
        self.stage_one_decoder = ResCatHead(dim, 3 * dim, 1)
        self.goals_2D_point_sub_graph = PointSubGraph(dim)
        self.goals_2D_cross_attention = DenseAttention(dim)
        self.stage_one_goals_2D_decoder = ResCatHead(dim, 4 * dim, 1)
        self.goals_2D_mlps = nn.Sequential(mlp(2, dim), mlp(dim), mlp(dim))
        self.complete_traj_cross_attention = DenseAttention(dim)
        self.complete_traj_decoder = ResCatHead(dim, 3 * dim, 2 * future_steps)

    @staticmethod
    def _attend(attention: DenseAttention, query: Tensor, keys: Tensor) -> Tensor:
        return attention(query.unsqueeze(0), keys.unsqueeze(0)).squeeze(0)

    def lane_log_prob(self, agent: Tensor, lanes: Tensor, context: Tensor) -> Tensor:
        """``agent [D]``, ``lanes [L, D]``, ``context [E, D]`` -> ``[L]`` log-probabilities."""
        att = self._attend(self.stage_one_cross_attention, lanes, context)
        x = torch.cat([agent.expand_as(lanes), lanes, att], dim=-1)
        return F.log_softmax(self.stage_one_decoder(x).squeeze(-1), dim=-1)

    def goal_log_prob(self, goals: Tensor, agent: Tensor, context: Tensor, lanes: Tensor) -> Tensor:
        """``goals [G, 2]``, ``agent [D]``, ``context [E, D]``, selected ``lanes [k, D]``
        -> ``[G]`` log-probabilities."""
        g = self.goals_2D_point_sub_graph(goals, agent)
        att_context = self._attend(self.goals_2D_cross_attention, g, context)
        att_lanes = self._attend(self.goals_2D_cross_attention, g, lanes)
        x = torch.cat([agent.expand_as(g), g, att_context, att_lanes], dim=-1)
        return F.log_softmax(self.stage_one_goals_2D_decoder(x).squeeze(-1), dim=-1)

    def complete(
        self,
        goals: Tensor,
        agent: Tensor,
        context: Tensor,
        detach: bool = False,
        hidden: list[Tensor] | None = None,
    ) -> Tensor:
        """Trajectories to ``goals [K, 2]``: ``[K, T, 2]`` positions.

        Args:
            goals: ``[K, 2]`` goals.
            agent: ``[D]`` agent feature.
            context: ``[E, D]`` scene polylines.
            detach: Detach the agent feature, the context and the goal embedding
                (training, as the official code).
            hidden: A list that receives the head's hidden feature ``[K, D]``.
        """
        target = self.goals_2D_mlps(goals)
        if detach:
            target, agent, context = target.detach(), agent.detach(), context.detach()
        att = self._attend(self.complete_traj_cross_attention, target, context)
        x = torch.cat([agent.expand_as(target), target, att], dim=-1)
        out = self.complete_traj_decoder(x, hidden)
        return out.view(goals.shape[0], self.future_steps, 2)
