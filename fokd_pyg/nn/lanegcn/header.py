"""LaneGCN's prediction header: ``K`` trajectories and a goal-conditioned score each.

For an actor feature ``x [N, D]``:

* regression: per mode ``k`` its own ``LinearRes`` (hidden ``h_k``, the
  ``decoder_hidden`` feature) and linear layer give ``T`` positions relative to the
  actor's current position (scene-frame axes);
* classification: the mode's goal, its last position ``g_k`` (detached), is embedded
  from the vector ``-g_k`` (current position minus goal) by a
  :class:`~.layers.PointEmbed`, fused with ``x`` by a ``LinearNorm(2 D -> D)``, and
  scored by ``LinearRes`` and a linear layer;
* the modes are sorted by descending score (LaneGCN's order: mode 0 is the most
  likely), and the hidden features follow them.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fokd_pyg.nn.lanegcn.layers import LinearNorm, LinearRes, PointEmbed

__all__ = ["GoalScorer", "Header"]


class GoalScorer(nn.Module):
    """Score one goal per mode: ``x [N, D]``, ``goal [N, K, 2]`` -> ``[N, K]``.

    Args:
        dim: Actor width ``D``.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.rel_embed = PointEmbed(dim, act=True)
        self.fuse = LinearNorm(2 * dim, dim)
        self.hidden = LinearRes(dim)
        self.score = nn.Linear(dim, 1)

    def forward(self, x: Tensor, goal: Tensor) -> Tensor:
        n, k, _ = goal.shape
        rel = self.rel_embed(-goal.reshape(n * k, 2))
        rep = x.unsqueeze(1).expand(n, k, x.shape[-1]).reshape(n * k, -1)
        h = self.fuse(torch.cat([rel, rep], dim=-1))
        return self.score(self.hidden(h)).view(n, k)


class Header(nn.Module):
    """Multimodal regression and goal scoring (see the module docstring).

    Args:
        dim: Actor width ``D``.
        future_steps: ``T``.
        num_modes: ``K``.
    """

    def __init__(self, dim: int, future_steps: int, num_modes: int) -> None:
        super().__init__()
        self.future_steps, self.num_modes = future_steps, num_modes
        self.reg_hidden = nn.ModuleList([LinearRes(dim) for _ in range(num_modes)])
        self.reg_out = nn.ModuleList([nn.Linear(dim, 2 * future_steps) for _ in range(num_modes)])
        self.goal = GoalScorer(dim)

    def decode(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Decode ``x [N, D]`` in head order: entry ``k`` of the mode axis is regression
        head ``k`` (``reg_hidden[k]``, ``reg_out[k]``).

        Returns:
            ``offset [N, K, T, 2]`` (positions minus the current one, scene-frame axes),
            ``score [N, K]`` and ``hidden [N, K, D]``, unsorted.
        """
        hidden = torch.stack([block(x) for block in self.reg_hidden], dim=1)
        offset = torch.stack([out(hidden[:, k]) for k, out in enumerate(self.reg_out)], dim=1)
        offset = offset.view(x.shape[0], self.num_modes, self.future_steps, 2)
        score = self.goal(x, offset[:, :, -1].detach())
        return offset, score, hidden

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Decode ``x [N, D]`` (:meth:`decode`) and sort the modes of every agent.

        Returns:
            ``offset [N, K, T, 2]``, ``score [N, K]`` and ``hidden [N, K, D]`` sorted by
            descending score: entry ``k`` is the agent's ``k``-th most likely mode (its
            rank), whichever head produced it.
        """
        offset, score, hidden = self.decode(x)
        score, order = score.sort(dim=1, descending=True)  # order [N, K]: head of rank k
        rows = torch.arange(x.shape[0], device=x.device).unsqueeze(1)
        return offset[rows, order], score, hidden[rows, order]
