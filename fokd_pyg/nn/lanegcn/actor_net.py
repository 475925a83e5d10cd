"""LaneGCN's actor network: a 1D residual CNN with a feature pyramid over the history.

Input (:func:`actor_inputs`): per agent ``[3, T_obs]`` channels ``(dx, dy, valid)`` in the
scene frame of :mod:`fokd_pyg.graph`, LaneGCN's actor input. As LaneGCN keeps only the
contiguous part of a track that ends at the current step ``T_obs - 1``, ``valid`` marks
that tail and the displacements are those between two steps of it (zero at its first
step and everywhere before it). An agent not observed at the current step has an empty
tail: all zeros.

Network (:class:`ActorNet`): three stages of two :class:`~.layers.ResBlock1d` (32, 64, 128
channels; the first block of stages 2 and 3 halves the time axis), a top-down pyramid
(each stage's output projected to ``D`` channels by a kernel-3 convolution with norm, the
coarser level upsampled by linear interpolation and added), a last residual block, and
the feature at the last step: ``[N, 3, T_obs] -> [N, D]``.
"""

from __future__ import annotations

from typing import NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.nn.lanegcn.layers import ConvNorm1d, ResBlock1d

__all__ = ["ActorInputs", "ActorNet", "actor_inputs"]

#: Channels of the three pyramid stages.
STAGE_DIMS = (32, 64, 128)


class ActorInputs(NamedTuple):
    """What LaneGCN reads of the agents of a graph or batch (``N`` agents).

    Attributes:
        features: ``[N, 3, T_obs]`` channels ``(dx, dy, valid)`` (scene frame).
        position: ``[N, 2]`` position at ``T_obs - 1`` (zero where unobserved).
        current: ``[N]`` bool, observed at ``T_obs - 1``.
    """

    features: Tensor
    position: Tensor
    current: Tensor


def actor_inputs(data: HeteroData) -> ActorInputs:
    """The :class:`ActorInputs` of ``data`` (see the module docstring)."""
    agent = data["agent"]
    t_obs = agent.x.shape[1]
    observed = ~agent.padding_mask[:, :t_obs]
    # tail[t]: every step t .. T_obs - 1 observed (reversed cumulative product)
    tail = observed.flip(1).cumprod(1).flip(1).bool()
    both = torch.zeros_like(tail)
    both[:, 1:] = tail[:, 1:] & tail[:, :-1]
    disp = agent.x * both.unsqueeze(-1).to(agent.x.dtype)
    features = torch.cat([disp, tail.unsqueeze(-1).to(disp.dtype)], dim=-1).transpose(1, 2)
    return ActorInputs(features.contiguous(), agent.pos[:, t_obs - 1], observed[:, t_obs - 1])


class ActorNet(nn.Module):
    """``[N, in_dim, T] -> [N, dim]`` (see the module docstring).

    Args:
        dim: Output width ``D`` (128).
        in_dim: Input channels (3).
        blocks_per_stage: Residual blocks per stage (2).
    """

    def __init__(self, dim: int = 128, in_dim: int = 3, blocks_per_stage: int = 2) -> None:
        super().__init__()
        stages = []
        prev = in_dim
        for i, width in enumerate(STAGE_DIMS):
            blocks = [ResBlock1d(prev, width, stride=1 if i == 0 else 2)]
            blocks += [ResBlock1d(width, width) for _ in range(blocks_per_stage - 1)]
            stages.append(nn.ModuleList(blocks))
            prev = width
        self.stages = nn.ModuleList(stages)
        self.lateral = nn.ModuleList([ConvNorm1d(w, dim, act=False) for w in STAGE_DIMS])
        self.output = ResBlock1d(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        """``x [N, in_dim, T]`` -> the last step's pyramid feature ``[N, dim]``."""
        levels = []
        for stage in self.stages:
            for block in cast(nn.Sequential, stage):
                x = block(x)
            levels.append(x)
        out = self.lateral[-1](levels[-1])
        for i in range(len(levels) - 2, -1, -1):
            size = levels[i].shape[-1]
            out = F.interpolate(out, size=size, mode="linear", align_corners=False)
            out = out + self.lateral[i](levels[i])
        return self.output(out)[:, :, -1]
