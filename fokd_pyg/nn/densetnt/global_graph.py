"""DenseTNT's global graph: two attention heads, each with its own softmax, concatenated,
and FOKD's equivalent agent / map / fusion decomposition per head.

Head ``h`` (width ``D / 2``) is a single-head joint-softmax attention from every agent
polyline to every polyline of its scene (:class:`fokd_pyg.nn.vectornet.global_graph.
GlobalGraph`: the VectorNet global graph), so that, with its own weights ``w^h``::

    f_global^h = W_a^h f_e_a^h + W_m^h f_e_m^h,   W_a^h + W_m^h = 1

and the outputs are the concatenations over heads: ``f_global = [f_global^1,
f_global^2]`` (DenseTNT's ``GlobalGraphRes``), ``f_e_a = [f_e_a^1, f_e_a^2]`` and
``f_e_m = [f_e_m^1, f_e_m^2]`` (taps ``fusion``, ``agent``, ``map``). The two heads weigh
agents and map differently, so ``f_global`` is ``W_a f_e_a + W_m f_e_m`` only head by head,
with ``W [N, 2]``.

Only agent polylines are queries: DenseTNT reads the global graph's output at its target
agent alone, so lane queries would be computed and dropped. The mapless student's heads
have the second branch of the VectorNet global graph (every agent polyline again as a
"map" key through its own key / value projections, in the same softmax).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from fokd_pyg.nn.vectornet.global_graph import GlobalGraph, GlobalGraphOutput

__all__ = ["MultiHeadGlobalGraph", "MultiHeadOutput"]


class MultiHeadOutput(NamedTuple):
    """The two-head global graph's output for ``N`` agent queries, width ``D``.

    Attributes:
        global_feature: ``[N, D]`` ``f_global`` (heads concatenated).
        agent_feature: ``[N, D]`` ``f_e_a`` per head, concatenated.
        map_feature: ``[N, D]`` ``f_e_m`` per head, concatenated.
        agent_weight: ``[N, H]`` ``W_a^h``.
        map_weight: ``[N, H]`` ``W_m^h``.
        heads: Every head's :class:`GlobalGraphOutput` (width ``D / H``).
    """

    global_feature: Tensor
    agent_feature: Tensor
    map_feature: Tensor
    agent_weight: Tensor
    map_weight: Tensor
    heads: tuple[GlobalGraphOutput, ...]


class MultiHeadGlobalGraph(nn.Module):
    """Global graph with ``num_heads`` separately normalised heads (module docstring).

    Args:
        dim: Input and output width ``D``.
        num_heads: ``H`` (2 in DenseTNT).
        second_branch: The mapless student's second agent branch.
    """

    def __init__(self, dim: int = 128, num_heads: int = 2, second_branch: bool = False) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not a multiple of num_heads {num_heads}")
        self.heads = nn.ModuleList(
            GlobalGraph(dim, dim // num_heads, second_branch) for _ in range(num_heads)
        )

    def forward(
        self,
        agent: Tensor,
        agent_batch: Tensor,
        map_polylines: Tensor | None = None,
        map_batch: Tensor | None = None,
    ) -> MultiHeadOutput:
        """Attend from every agent to every polyline of its scene.

        Args:
            agent: ``[N, D]`` agent polyline features (queries and keys).
            agent_batch: ``[N]`` scene of every agent.
            map_polylines: ``[M, D]`` lane polyline features (teacher), or None.
            map_batch: ``[M]`` scene of every lane polyline.
        """
        heads = tuple(h(agent, agent_batch, map_polylines, map_batch) for h in self.heads)
        return MultiHeadOutput(
            global_feature=torch.cat([h.global_feature for h in heads], -1),
            agent_feature=torch.cat([h.agent_feature for h in heads], -1),
            map_feature=torch.cat([h.map_feature for h in heads], -1),
            agent_weight=torch.stack([h.agent_weight for h in heads], -1),
            map_weight=torch.stack([h.map_weight for h in heads], -1),
            heads=heads,
        )
