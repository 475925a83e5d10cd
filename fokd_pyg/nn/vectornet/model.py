"""VectorNet (Gao et al., CVPR 2020) on PyG: map-based teacher or mapless student."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.taps import Tap
from fokd_pyg.nn.vectornet.decoder import GaussianDecoder
from fokd_pyg.nn.vectornet.global_graph import GlobalGraph, GlobalGraphOutput
from fokd_pyg.nn.vectornet.polylines import (
    AGENT_VECTOR_DIM,
    LANE_VECTOR_DIM,
    agent_polylines,
    lane_polylines,
    scene_ids,
)
from fokd_pyg.nn.vectornet.subgraph import PolylineSubgraph

__all__ = ["MAP_SOURCES", "VectorNet"]

#: ``map_source`` values: the map-based teacher and the mapless student.
MAP_SOURCES = ("lane", "proxy")


class VectorNet(nn.Module):
    """VectorNet with ``K`` Gaussian modes and FOKD's equivalent agent / map features.

    Agent tracks and lane chunks become polylines (:mod:`.polylines`), each encoded by a
    3-layer polyline subgraph (:class:`.PolylineSubgraph`, one for agents, one for
    lanes); one global-graph layer (:class:`.GlobalGraph`) lets every agent attend, with
    one joint softmax, to every polyline of its scene; a Gaussian decoder
    (:class:`.GaussianDecoder`) reads ``[f_global, p_self]``. Everything before the
    decoder works in the scene frame of :mod:`fokd_pyg.graph`; the decoder's positions
    (offsets from the agent's current position, scene axes) are rotated into each agent's
    frame, and its standard deviations are read directly as agent-frame (along-track,
    lateral) ones.

    ``map_source="proxy"`` is the mapless student: it reads no map node at all (neither
    ``lane`` nor the per-segment ``proxy`` nodes, whose content, the agent tracks, is
    already its agent polylines); the lane branch is replaced by a second agent-attention
    branch (own key / value projections over the agent polylines) inside the same joint
    softmax, whose normalised aggregate is its ``map`` feature.

    Parameters (``embed_dim=64``, ``num_modes=6``, ``future_steps=30``): teacher 97,849
    (agent subgraph 17,664, lane subgraph 17,536, global graph 24,768, decoder 37,881),
    mapless student 96,825 (no lane subgraph; global graph 41,280 with the second
    branch's key / value projections, 16,512): the student has 1,024 fewer.

    Input: a :class:`~fokd_pyg.graph.SceneGraph` or a batch of them (never modified).
    Output ``dict``:

    * ``loc [N, K, T_fut, 2]``: Gaussian means in each agent's own frame (origin at its
      position at ``T_obs - 1``);
    * ``scale [N, K, T_fut, 2]``: Gaussian standard deviations ``ELU + 1 + 1e-3``;
    * ``pi [N, K]``: mode logits.

    Taps (masks ``[N]``: agent observed at ``T_obs - 1``):

    * ``agent``: equivalent agent feature ``f_e_a = sum_a (w_a / W_a) f_a`` ``[N, D]``;
    * ``map``: equivalent map feature ``f_e_m = sum_m (w_m / W_m) f_m`` ``[N, D]`` (zero
      rows where a query has no map key, ``W_m = 0``); the student's second branch;
    * ``fusion``: the global feature ``f_global = W_a f_e_a + W_m f_e_m`` ``[N, D]``;
    * ``decoder_hidden``: ``[N, K, D]``.

    Args:
        map_source: ``"lane"`` (teacher) or ``"proxy"`` (mapless student).
        embed_dim: Global-graph width ``D`` and subgraph width ``H`` (64 in the paper).
        num_modes: ``K``.
        future_steps: ``T_fut``.
        num_subgraph_layers: Layers of each polyline subgraph (3 in the paper).
        max_lane_segments: Most segments of one lane polyline (longer lanes are cut).
        dropout: Dropout on the decoder context (the paper uses none).
        min_scale: Smallest standard deviation.
    """

    output_distribution = "gaussian"
    #: What ``fokd distill`` matches by default, and the paper's VectorNet KD weights.
    distill_taps = ("agent", "map", "fusion")
    distill_schedules = ("vectornet-fd", "vectornet-od")

    def __init__(
        self,
        map_source: str = "lane",
        embed_dim: int = 64,
        num_modes: int = 6,
        future_steps: int = 30,
        num_subgraph_layers: int = 3,
        max_lane_segments: int = 10,
        dropout: float = 0.0,
        min_scale: float = 1e-3,
    ) -> None:
        super().__init__()
        if map_source not in MAP_SOURCES:
            raise ValueError(f"map_source must be 'lane' or 'proxy', got {map_source!r}")
        if max_lane_segments < 1:
            raise ValueError(f"max_lane_segments must be >= 1, got {max_lane_segments}")
        self.map_source = map_source
        self.embed_dim, self.num_modes, self.future_steps = embed_dim, num_modes, future_steps
        self.max_lane_segments = max_lane_segments
        self.agent_subgraph = PolylineSubgraph(AGENT_VECTOR_DIM, embed_dim, num_subgraph_layers)
        width = self.agent_subgraph.out_dim
        self.lane_subgraph = (
            PolylineSubgraph(LANE_VECTOR_DIM, embed_dim, num_subgraph_layers)
            if self.requires_map
            else None
        )
        self.global_graph = GlobalGraph(width, embed_dim, second_branch=not self.requires_map)
        self.decoder = GaussianDecoder(
            embed_dim + width, embed_dim, future_steps, num_modes, min_scale, dropout
        )
        self.tap_agent, self.tap_map, self.tap_fusion = Tap("agent"), Tap("map"), Tap("fusion")

    @property
    def requires_map(self) -> bool:
        """True for the map-based teacher (``map_source="lane"``)."""
        return self.map_source == "lane"

    def encode(self, data: HeteroData) -> tuple[Tensor, GlobalGraphOutput]:
        """Agent polyline features ``[N, 2H]`` and the global graph's output."""
        agents = agent_polylines(data)
        agent_feat = self.agent_subgraph(agents.features, agents.polyline, agents.num_polylines)
        if self.lane_subgraph is None:
            return agent_feat, self.global_graph(agent_feat, agents.batch)
        if "lane" not in data.node_types:
            raise ValueError(
                "VectorNet(map_source='lane') is a map-based teacher and needs 'lane' nodes, "
                f"but the batch has no 'lane' node type (scenes {scene_ids(data)})"
            )
        lanes = lane_polylines(data, self.max_lane_segments)
        lane_feat = self.lane_subgraph(lanes.features, lanes.polyline, lanes.num_polylines)
        return agent_feat, self.global_graph(agent_feat, agents.batch, lane_feat, lanes.batch)

    def forward(self, data: HeteroData) -> dict[str, Tensor]:
        """Predict every agent's future; see the class docstring for the output."""
        agent = data["agent"]
        if "y" in agent and agent.y.shape[1] != self.future_steps:
            raise ValueError(
                f"VectorNet(future_steps={self.future_steps}) got agent.y with "
                f"{agent.y.shape[1]} future steps (scenes {scene_ids(data)})"
            )
        t_obs = agent.x.shape[1]
        mask = ~agent.padding_mask[:, t_obs - 1]
        agent_feat, out = self.encode(data)
        self.tap_agent(out.agent_feature, mask)
        self.tap_map(out.map_feature, mask)
        fused = self.tap_fusion(out.global_feature, mask)
        loc, scale, pi = self.decoder(torch.cat([fused, agent_feat], dim=-1), mask)
        num = loc.shape[0]
        loc = to_agent_frame(loc.reshape(num, -1, 2), agent.heading).view(loc.shape)
        return {"loc": loc, "scale": scale, "pi": pi}
