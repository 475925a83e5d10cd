"""VectorNet (Gao et al., CVPR 2020) on PyG: map-based teacher or mapless student."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.nn.contract import Recipe, check_input
from fokd_pyg.nn.frames import rotate_into, to_agent_frame
from fokd_pyg.nn.taps import Tap
from fokd_pyg.nn.vectornet.decoder import GaussianDecoder
from fokd_pyg.nn.vectornet.global_graph import GlobalGraph, GlobalGraphOutput
from fokd_pyg.nn.vectornet.polylines import (
    AGENT_VECTOR_DIM,
    LANE_VECTOR_DIM,
    Polylines,
    agent_polylines,
    lane_polylines,
    node_batch,
    scene_ids,
)
from fokd_pyg.nn.vectornet.subgraph import PolylineSubgraph

__all__ = ["FRAMES", "TRAIN_AGENTS", "VectorNet"]

#: ``frame`` values: the coordinates the polylines are encoded in.
FRAMES = ("focal", "scene")
#: ``train_agents`` values: whose futures the training loss reads.
TRAIN_AGENTS = ("all", "focal")


class VectorNet(nn.Module):
    """VectorNet with ``K`` Gaussian modes and FOKD's equivalent agent / map features.

    Agent tracks and lane chunks become polylines (:mod:`.polylines`), each encoded by a
    3-layer polyline subgraph (:class:`.PolylineSubgraph`, one for agents, one for
    lanes); one global-graph layer (:class:`.GlobalGraph`) lets every agent attend, with
    one joint softmax, to every polyline of its scene; a Gaussian decoder
    (:class:`.GaussianDecoder`) reads ``[f_global, p_self]``.

    Coordinates (``frame``): with ``"focal"`` (default, as the paper, which normalises
    every vector around the target agent's last observed position) each scene's vectors
    are expressed in its focal agent's frame, origin at the focal agent's position at
    ``T_obs - 1`` and x along its heading, so the focal agent, the one evaluated, sees
    its surroundings in the same canonical pose in every scene; with ``"scene"`` they
    stay in the scene frame of :mod:`fokd_pyg.graph` (the AV's pose). The decoder's
    positions (offsets from the agent's current position, axes of that frame) are
    rotated into each agent's own frame, and its standard deviations are read directly
    as agent-frame (along-track, lateral) ones. Either way the outputs are invariant to
    a rigid motion of the world.

    ``input="mapless"`` is the mapless student: it reads no map node at all (neither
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
        input: ``"map"`` (teacher) or ``"mapless"`` (mapless student).
        embed_dim: Global-graph width ``D`` and subgraph width ``H`` (64 in the paper).
        num_modes: ``K``.
        future_steps: ``T_fut``.
        num_subgraph_layers: Layers of each polyline subgraph (3 in the paper).
        max_lane_segments: Most segments of one lane polyline (longer lanes are cut).
        dropout: Dropout on the decoder context (the paper uses none).
        min_scale: Smallest standard deviation.
        frame: ``"focal"`` or ``"scene"``, see above.
        length_scale: Metres per unit of the vector coordinates fed to the subgraphs
            (start and end points are divided by it). Every subgraph layer starts with
            ``LayerNorm(Linear(v))``, which is blind to the scale of ``v`` wherever the
            coordinates dwarf the bias and the categorical features, so in raw metres a
            lane 5 m ahead and one 50 m ahead in the same direction look alike; units of
            ``length_scale`` metres keep distances visible.
        map_radius: If set, only lane segments whose midpoint lies within this many
            metres of the scene's focal agent (at ``T_obs - 1``) become map polylines
            (needs ``agent.focal_index``); None: every lane segment of the graph.
        score_scale: Factor on the attention scores ``q . k``; None: ``1 / sqrt(D)``.
        train_agents: ``"focal"`` (default): the loss reads only each scene's focal
            agent, as the VectorNet paper predicts the target agent; ``"all"``: every
            agent's future, as HiVT. :meth:`targets` applies it; predictions are made for
            every agent either way.
        historical_steps: ``T_obs``, checked against the data.
    """

    output_distribution = "gaussian"
    distill_taps = ("agent", "map", "fusion")
    decoder_hidden_tap = "decoder_hidden"
    #: The paper's VectorNet weights: lambda_fd 1 and lambda_od 50, both 0.1 from epoch 10.
    paper_schedules = ("1,0.1@10", "50,0.1@10")
    recipes = {
        "default": Recipe(
            lr=2e-3,
            epochs=16,
            lambda_od="5,0.1@10",
            distill={"mode_matching": "winner", "num_samples": 8},
            source="measured on Argoverse 1 mini (docs/results.md)",
        ),
        "paper": Recipe(
            lr=1e-3, source="the VectorNet paper's initial lr (its step decay is not reproduced)"
        ),
    }

    def __init__(
        self,
        input: str = "map",
        embed_dim: int = 64,
        num_modes: int = 6,
        future_steps: int = 30,
        num_subgraph_layers: int = 3,
        max_lane_segments: int = 10,
        dropout: float = 0.0,
        min_scale: float = 1e-3,
        frame: str = "focal",
        length_scale: float = 1.0,
        map_radius: float | None = None,
        score_scale: float | None = None,
        train_agents: str = "focal",
        historical_steps: int = 20,
    ) -> None:
        super().__init__()
        self.input = check_input(input, "VectorNet")
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self.frame = frame
        if not length_scale > 0:
            raise ValueError(f"length_scale must be > 0, got {length_scale}")
        self.length_scale = float(length_scale)
        if map_radius is not None and not map_radius > 0:
            raise ValueError(f"map_radius must be > 0 or None, got {map_radius}")
        self.map_radius = map_radius
        if train_agents not in TRAIN_AGENTS:
            raise ValueError(f"train_agents must be one of {TRAIN_AGENTS}, got {train_agents!r}")
        self.train_agents = train_agents
        if max_lane_segments < 1:
            raise ValueError(f"max_lane_segments must be >= 1, got {max_lane_segments}")
        self.embed_dim, self.num_modes, self.future_steps = embed_dim, num_modes, future_steps
        self.historical_steps = historical_steps
        self.max_lane_segments = max_lane_segments
        self.agent_subgraph = PolylineSubgraph(AGENT_VECTOR_DIM, embed_dim, num_subgraph_layers)
        width = self.agent_subgraph.out_dim
        self.lane_subgraph = (
            PolylineSubgraph(LANE_VECTOR_DIM, embed_dim, num_subgraph_layers)
            if self.requires_map
            else None
        )
        self.global_graph = GlobalGraph(
            width, embed_dim, second_branch=not self.requires_map, score_scale=score_scale
        )
        self.decoder = GaussianDecoder(
            embed_dim + width, embed_dim, future_steps, num_modes, min_scale, dropout
        )
        self.tap_agent, self.tap_map, self.tap_fusion = Tap("agent"), Tap("map"), Tap("fusion")

    @property
    def requires_map(self) -> bool:
        """True for the map-based teacher (``input="map"``)."""
        return self.input == "map"

    def frame_of_scenes(self, data: HeteroData) -> tuple[Tensor, Tensor] | None:
        """Origin ``[B, 2]`` and heading ``[B]`` of every scene's encoding frame (scene
        frame coordinates), or None for ``frame="scene"``."""
        if self.frame == "scene":
            return None
        agent = data["agent"]
        focal = _focal_index(data, "frame='focal'")
        return agent.pos[focal, -1], agent.heading[focal]

    def targets(self, data: HeteroData) -> tuple[Tensor, Tensor]:
        """``(y [N, T_fut, 2], valid [N, T_fut])`` of the training loss: the agents'
        futures in their own frames, ``valid`` cleared for every non-focal agent with
        ``train_agents="focal"``."""
        y, valid = agent_frame_targets(data)
        if self.train_agents == "all":
            return y, valid
        focal = torch.zeros(valid.shape[0], dtype=torch.bool, device=valid.device)
        focal[_focal_index(data, "train_agents='focal'")] = True
        return y, valid & focal.unsqueeze(-1)

    def kept_lanes(self, data: HeteroData) -> Tensor | None:
        """``[L]`` bool, the lane segments within ``map_radius`` of their scene's focal
        agent, or None without ``map_radius``."""
        if self.map_radius is None:
            return None
        lane = data["lane"]
        focal_pos = data["agent"].pos[_focal_index(data, "map_radius=..."), -1]  # [B, 2]
        middle = lane.position + 0.5 * lane.vector
        distance = (middle - focal_pos[node_batch(data, "lane")]).norm(dim=-1)
        return distance <= self.map_radius

    def encode(
        self, data: HeteroData, frame: tuple[Tensor, Tensor] | None = None
    ) -> tuple[Tensor, GlobalGraphOutput]:
        """Agent polyline features ``[N, 2H]`` and the global graph's output, encoded in
        ``frame`` (per-scene origin ``[B, 2]`` and heading ``[B]``; None: scene frame)."""
        agents = agent_polylines(data)
        if frame is not None:
            agents = _into_frame(agents, agents.batch[agents.polyline], frame)
        agents = _scaled(agents, self.length_scale)
        agent_feat = self.agent_subgraph(agents.features, agents.polyline, agents.num_polylines)
        if self.lane_subgraph is None:
            return agent_feat, self.global_graph(agent_feat, agents.batch)
        if "lane" not in data.node_types:
            raise ValueError(
                "VectorNet(input='map') is a map-based teacher and needs 'lane' nodes, "
                f"but the batch has no 'lane' node type (scenes {scene_ids(data)})"
            )
        lanes = lane_polylines(data, self.max_lane_segments, self.kept_lanes(data))
        if frame is not None:
            lanes = _into_frame(lanes, lanes.batch[lanes.polyline], frame)
        lanes = _scaled(lanes, self.length_scale)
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
        if t_obs != self.historical_steps:
            raise ValueError(
                f"VectorNet(historical_steps={self.historical_steps}) got agent.x with "
                f"{t_obs} observed steps (scenes {scene_ids(data)})"
            )
        mask = ~agent.padding_mask[:, t_obs - 1]
        frame = self.frame_of_scenes(data)
        agent_feat, out = self.encode(data, frame)
        self.tap_agent(out.agent_feature, mask)
        self.tap_map(out.map_feature, mask)
        fused = self.tap_fusion(out.global_feature, mask)
        loc, scale, pi = self.decoder(torch.cat([fused, agent_feat], dim=-1), mask)
        num = loc.shape[0]
        heading = agent.heading
        if frame is not None:  # decoder axes are the focal frame's
            heading = heading - frame[1][node_batch(data, "agent")]
        loc = to_agent_frame(loc.reshape(num, -1, 2), heading).view(loc.shape)
        return {"loc": loc, "scale": scale, "pi": pi}


def _into_frame(polylines: Polylines, scene: Tensor, frame: tuple[Tensor, Tensor]) -> Polylines:
    """``polylines`` with start / end points (feature columns 0-3) expressed in the frame
    (origin ``[B, 2]``, heading ``[B]``) of each vector's scene ``scene [V]``."""
    origin, heading = frame
    center = origin.index_select(0, scene)
    cos, sin = torch.cos(heading).index_select(0, scene), torch.sin(heading).index_select(0, scene)
    feats = polylines.features
    start = rotate_into(feats[:, 0:2] - center, cos, sin)
    end = rotate_into(feats[:, 2:4] - center, cos, sin)
    features = torch.cat([start, end, feats[:, 4:]], dim=-1)
    return Polylines(features, polylines.polyline, polylines.batch)


def _focal_index(data: HeteroData, option: str) -> Tensor:
    """``[B]`` focal agent of every scene; ``option`` names what needs it in the error."""
    agent = data["agent"]
    if "focal_index" not in agent:
        raise ValueError(f"VectorNet({option}) needs agent.focal_index (scenes {scene_ids(data)})")
    return agent.focal_index.view(-1)


def _scaled(polylines: Polylines, length_scale: float) -> Polylines:
    """``polylines`` with start / end points (feature columns 0-3) divided by
    ``length_scale``."""
    if length_scale == 1.0:
        return polylines
    feats = polylines.features
    features = torch.cat([feats[:, 0:4] / length_scale, feats[:, 4:]], dim=-1)
    return Polylines(features, polylines.polyline, polylines.batch)
