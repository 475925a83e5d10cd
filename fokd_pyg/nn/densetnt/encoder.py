"""DenseTNT's encoder: polyline subgraph, agent-to-lane fusion, two-head global graph.

1. every agent track and lane polyline of a scene, in its focal frame
   (:mod:`~fokd_pyg.nn.densetnt.vectors`), is encoded by one shared
   :class:`~fokd_pyg.nn.densetnt.subgraph.PolylineSubgraph`;
2. **A2L** (LaneGCN's agent-to-lane fusion, one layer): every lane attends to the lanes
   of its scene and the scene's focal agent, ``l = l + Attn(l, [lanes, focal])``;
3. the global graph (:class:`~fokd_pyg.nn.densetnt.global_graph.MultiHeadGlobalGraph`)
   from every agent to every polyline (agents and fused lanes) of its scene.

Lane scoring reads the lanes' subgraph features before A2L. The official code encodes
the lanes a second time for it, alone; with its padding that second encoding differs
(its polylines are padded to the longest lane, not the longest polyline of the scene),
so ``official_padding=True`` encodes twice and the clean default once.

The mapless encoder (``with_map=False``) has no lanes and no A2L; its global graph's
"map" branch is a second agent branch in the same softmax.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData
from torch_geometric.utils import scatter, to_dense_batch

from fokd_pyg.nn.densetnt.global_graph import MultiHeadGlobalGraph, MultiHeadOutput
from fokd_pyg.nn.densetnt.layers import DenseAttention
from fokd_pyg.nn.densetnt.subgraph import PolylineSubgraph
from fokd_pyg.nn.densetnt.vectors import (
    LaneVectors,
    Vectors,
    agent_vectors,
    focal_index,
    lane_vectors,
)
from fokd_pyg.nn.vectornet.polylines import scene_ids

__all__ = ["DenseTNTEncoder", "EncoderOutput"]


class EncoderOutput(NamedTuple):
    """The encoder's features (``N`` agents, ``P`` lane polylines, width ``D``).

    Attributes:
        agent: ``[N, D]`` agent polyline features.
        agent_batch: ``[N]`` scene of every agent.
        lane: ``[P, D]`` lane features after A2L (None without map).
        lane_states: ``[P, D]`` lane subgraph features, for lane scoring (None without map).
        lanes: The lane polylines (None without map).
        graph: The global graph's output for the ``N`` agent queries.
    """

    agent: Tensor
    agent_batch: Tensor
    lane: Tensor | None
    lane_states: Tensor | None
    lanes: LaneVectors | None
    graph: MultiHeadOutput


def _scene_max(lengths: Tensor, batch: Tensor, num_scenes: int) -> Tensor:
    """``[P]``: the longest polyline of every polyline's scene."""
    return scatter(lengths, batch, dim=0, dim_size=num_scenes, reduce="max")[batch]


class DenseTNTEncoder(nn.Module):
    """Encoder (module docstring).

    Args:
        dim: Width ``D`` of vectors and features (128).
        depth: Subgraph attention layers (3).
        with_map: Teacher (lanes, A2L) or mapless student (second agent branch).
        official_padding: Padded subgraph rows take part, and lanes are encoded twice,
            as the official code (module docstring); False: clean.
        max_lane_segments: Segments of one lane polyline (9: ten points).
        map_range: Half side of the lane box around the focal agent (None: all lanes).
    """

    def __init__(
        self,
        dim: int = 128,
        depth: int = 3,
        with_map: bool = True,
        official_padding: bool = False,
        max_lane_segments: int = 9,
        map_range: float | None = 50.0,
    ) -> None:
        super().__init__()
        self.dim, self.with_map, self.official_padding = dim, with_map, official_padding
        self.max_lane_segments, self.map_range = max_lane_segments, map_range
        self.point_level_sub_graph = PolylineSubgraph(dim, depth, 2, not official_padding)
        self.laneGCN_A2L = DenseAttention(dim) if with_map else None
        self.global_graph = MultiHeadGlobalGraph(dim, 2, second_branch=not with_map)

    def _subgraph(self, groups: list[Vectors], num_scenes: int) -> list[Tensor]:
        """Encode the polylines of ``groups`` together (the official code's one call per
        scene over all of them); one ``[P_i, D]`` per group."""
        sizes = [g.num_polylines for g in groups]
        offsets = torch.tensor([0, *sizes[:-1]]).cumsum(0).tolist()
        vectors = torch.cat([g.features for g in groups])
        polyline = torch.cat([g.polyline + o for g, o in zip(groups, offsets)])
        pad = None
        if self.official_padding:
            lengths = torch.cat([g.lengths() for g in groups])
            pad = _scene_max(lengths, torch.cat([g.batch for g in groups]), num_scenes)
        out = self.point_level_sub_graph(vectors, polyline, sum(sizes), pad)
        return list(out.split(sizes))

    def fuse_lanes(self, lane: Tensor, lane_batch: Tensor, focal: Tensor) -> Tensor:
        """A2L: ``lane [P, D]`` + attention to the scene's lanes and focal agent
        ``focal [B, D]``."""
        assert self.laneGCN_A2L is not None
        if lane.shape[0] == 0:
            return lane
        query, real = to_dense_batch(lane, lane_batch, batch_size=focal.shape[0])
        keys = torch.cat([query, focal.unsqueeze(1)], 1)  # [B, L + 1, D]
        mask = torch.cat([real, real.new_ones(real.shape[0], 1)], 1)
        return lane + self.laneGCN_A2L(query, keys, mask)[real]

    def forward(self, data: HeteroData, frame: tuple[Tensor, Tensor]) -> EncoderOutput:
        """Encode a batch in the focal frames ``frame`` (origin ``[B, 2]``, angle ``[B]``)."""
        num_scenes = int(frame[0].shape[0])
        agents = agent_vectors(data, frame, self.dim)
        if not self.with_map:
            (agent,) = self._subgraph([agents], num_scenes)
            graph = self.global_graph(agent, agents.batch)
            return EncoderOutput(agent, agents.batch, None, None, None, graph)
        if "lane" not in data.node_types:
            raise ValueError(
                "DenseTNT is a map-based teacher and needs 'lane' nodes, but the batch has "
                f"no 'lane' node type (scenes {scene_ids(data)})"
            )
        lanes = lane_vectors(data, frame, self.dim, self.max_lane_segments, self.map_range)
        agent, lane = self._subgraph([agents, lanes], num_scenes)
        lane_states = self._subgraph([lanes], num_scenes)[0] if self.official_padding else lane
        fused = self.fuse_lanes(lane, lanes.batch, agent[focal_index(data)])
        graph = self.global_graph(agent, agents.batch, fused, lanes.batch)
        return EncoderOutput(agent, agents.batch, fused, lane_states, lanes, graph)
