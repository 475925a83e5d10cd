"""LaneGCN (Liang et al., ECCV 2020) on PyG: map-based teacher or mapless student."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.nn.contract import Recipe, check_input
from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.lanegcn.actor_net import ActorInputs, ActorNet, actor_inputs
from fokd_pyg.nn.lanegcn.attention import A2A, A2M, M2A, empty_context, radius_edges
from fokd_pyg.nn.lanegcn.header import Header
from fokd_pyg.nn.lanegcn.lane_conv import LaneConvStack, MapNet, relation_edges
from fokd_pyg.nn.lanegcn.lane_graph import (
    check_lane_edges,
    lane_nodes,
    lane_relations,
    node_batch,
    num_scenes,
    relation_names,
    scene_names,
)
from fokd_pyg.nn.lanegcn.loss import LaneGCNLoss
from fokd_pyg.nn.taps import Tap

__all__ = ["LaneGCN"]


class LaneGCN(nn.Module):
    """LaneGCN, parameter-for-parameter the official model, with ``K`` Gaussian modes.

    Teacher (``input="map"``): actor net (:class:`.ActorNet`), map net
    (:class:`.MapNet`), the fusion cycle A2M -> M2M -> M2A -> A2A
    (:mod:`.attention`, :class:`.LaneConvStack`) and the header (:class:`.Header`).
    Mapless student (``input="mapless"``): actor net -> A2A -> header; it reads no map
    node (neither ``lane`` nor ``proxy``).

    Coordinates: LaneGCN works in one frame per scene, the scene frame of
    :mod:`fokd_pyg.graph` (origin at the AV's, else the focal agent's, current position,
    x along its last displacement). Its trajectories (offsets from each actor's current
    position) are rotated into each agent's own frame (by its ``heading``); as the scene
    frame moves with the world, the outputs are invariant to a rigid motion of it.

    Actors: every agent of the graph is predicted. Only agents observed at
    ``T_obs - 1`` take part in the attention (LaneGCN drops the others; here they get
    no edge and their outputs are meaningless, masked by the targets). LaneGCN also drops
    actors farther than 100 m from the origin; here every agent is kept.

    Scale: LaneGCN predicts points, and so does this model: its loss is LaneGCN's own
    (:class:`~.loss.LaneGCNLoss`), and its ``scale`` output is a constant 1 that only
    fills the output contract (nothing reads it for LaneGCN). As a teacher it declares
    ``deterministic_output``: output KD scores its trajectories themselves. The paper's
    variance branch for Gaussian output KD is the distiller's training-only adjusted-scale
    head on the student's ``decoder_hidden`` tap (the header's per-mode hidden
    features; :class:`~fokd_pyg.distill.output.AdjustedScaleHead`), so the trained
    networks are LaneGCN's architecture exactly.

    Parameters (official counts, ``D = 128``, ``K = 6``, ``T = 30``): teacher 3,701,161
    (actor net 422,720, map net 1,084,672, A2M 282,624, M2M 1,050,624, M2A 265,472,
    A2A 265,472, header 329,577); mapless student 1,017,769.

    Input: a :class:`~fokd_pyg.graph.SceneGraph` or a batch of them (never modified). A
    scene may have lanes without lane -> lane edges, or no lane near an agent (empty
    relations and edge sets); a lane -> lane edge to a node its scene lacks is refused
    (:func:`~.lane_graph.check_lane_edges`). Output ``dict``:

    * ``loc [N, K, T_fut, 2]``: positions relative to the current one, agent frame;
    * ``scale [N, K, T_fut, 2]``: ones (see above);
    * ``pi [N, K]``: LaneGCN's mode scores (descending: modes are sorted).

    Taps (masks ``[N]``: agent observed at ``T_obs - 1``):

    * ``agent``: the actor net's output ``[N, D]``;
    * ``map``: the actor feature entering A2A ``[N, D]``: after M2A (map-fused) for the
      teacher, the actor net's output for the student (which it stands in for);
    * ``global``: the actor feature after A2A, the header's input ``[N, D]``;
    * ``decoder_hidden``: each mode's regression hidden feature ``[N, K, D]``.

    Mode pairing in output KD. LaneGCN declares no pairing of its own (its recipes set
    no ``mode_matching``), so the Distiller's default ``"index"`` pairs entry ``k`` of the
    student's mode axis with entry ``k`` of the teacher's
    (:mod:`fokd_pyg.distill.output`). Both models sort their modes per agent by
    descending score (:class:`.Header`), so entry ``k`` is the ``k``-th most likely mode,
    not regression head ``k``: the student's rank-``k`` mode learns the teacher's
    rank-``k`` trajectory (whichever head produced either), and the mode cross-entropy
    compares the two sorted score vectors. The pairing is by rank because the sorted
    modes are what LaneGCN outputs (the official header sorts them too, and the teacher
    cache stores them so); its head order never leaves :meth:`.Header.decode`, and a
    separately trained student's head ``k`` has no reason to mean the teacher's head
    ``k`` either. ``mode_matching="trajectory"`` or ``"winner"`` pair by distance and do
    not depend on the order.

    Args:
        input: ``"map"`` (teacher) or ``"mapless"`` (mapless student).
        embed_dim: ``D`` (LaneGCN's ``n_actor = n_map = 128``).
        num_modes: ``K``.
        historical_steps: ``T_obs``, checked against the data.
        future_steps: ``T_fut``.
        num_scales: Dilations ``1, 2, ..., 2^(num_scales - 1)`` of the lane convolution.
        actor2map_dist: A2M radius (m).
        map2actor_dist: M2A radius (m).
        actor2actor_dist: A2A radius (m).
        lateral_edges: The lane convolution reads the ``left`` / ``right`` lane edges
            (LaneGCN); False leaves those relations empty, the same parameters, to
            measure what the lateral edges are worth.
    """

    output_distribution = "gaussian"
    #: LaneGCN predicts points: as a teacher, output KD scores its trajectories
    #: themselves (its constant scale is not sampled from).
    deterministic_output = True
    #: The map net's lane convolution runs over the lane -> lane edge types.
    reads_lane_edges = True

    @classmethod
    def graph_options(cls, num_scales: int = 6, **_: Any) -> dict[str, Any]:
        """Graphs built for LaneGCN store its dilated successor relations (``num_scales``
        of them, :func:`~fokd_pyg.graph.build_graph`'s ``lane_dilations``)."""
        return {"lane_dilations": num_scales}

    distill_taps = ("global",)
    decoder_hidden_tap = "decoder_hidden"
    #: The FOKD paper's LaneGCN weights: lambda_fd 10 and lambda_od 1, 0.01 and 0.001
    #: from epoch 30.
    paper_schedules = ("10,0.01@30", "1,0.001@30")
    recipes = {
        "default": Recipe(
            lr=1e-3,
            epochs=16,
            source="not yet measured here: LaneGCN's lr over the library's usual 16 epochs",
        ),
        "paper": Recipe(
            lr=1e-3,
            epochs=36,
            source="LaneGCN paper and code: Adam, lr 1e-3 for 36 epochs (its drop to 1e-4 "
            "at epoch 32 is not reproduced)",
        ),
    }

    def __init__(
        self,
        input: str = "map",
        embed_dim: int = 128,
        num_modes: int = 6,
        historical_steps: int = 20,
        future_steps: int = 30,
        num_scales: int = 6,
        actor2map_dist: float = 7.0,
        map2actor_dist: float = 6.0,
        actor2actor_dist: float = 100.0,
        lateral_edges: bool = True,
    ) -> None:
        super().__init__()
        self.input = check_input(input, "LaneGCN")
        self.embed_dim, self.num_modes = embed_dim, num_modes
        self.historical_steps, self.future_steps = historical_steps, future_steps
        self.num_scales = num_scales
        self.actor2map_dist, self.map2actor_dist = float(actor2map_dist), float(map2actor_dist)
        self.actor2actor_dist = float(actor2actor_dist)
        self.lateral_edges = bool(lateral_edges)
        self.actor_net = ActorNet(embed_dim)
        self.map_net: MapNet | None = None
        self.a2m: A2M | None = None
        self.m2m: LaneConvStack | None = None
        self.m2a: M2A | None = None
        if self.requires_map:
            num_relations = len(relation_names(num_scales))
            self.map_net = MapNet(embed_dim, num_relations)
            self.a2m = A2M(embed_dim, embed_dim)
            self.m2m = LaneConvStack(embed_dim, num_relations)
            self.m2a = M2A(embed_dim, embed_dim)
        self.a2a = A2A(embed_dim, embed_dim)
        self.header = Header(embed_dim, future_steps, num_modes)
        self.loss = LaneGCNLoss()
        self.tap_agent, self.tap_map, self.tap_global = Tap("agent"), Tap("map"), Tap("global")
        self.tap_decoder_hidden = Tap("decoder_hidden")

    @property
    def requires_map(self) -> bool:
        """True for the map-based teacher (``input="map"``)."""
        return self.input == "map"

    def _check(self, data: HeteroData) -> None:
        agent = data["agent"]
        if agent.x.shape[1] != self.historical_steps:
            raise ValueError(
                f"LaneGCN(historical_steps={self.historical_steps}) got agent.x with "
                f"{agent.x.shape[1]} observed steps (scenes {scene_names(data)})"
            )
        if "y" in agent and agent.y.shape[1] != self.future_steps:
            raise ValueError(
                f"LaneGCN(future_steps={self.future_steps}) got agent.y with "
                f"{agent.y.shape[1]} future steps (scenes {scene_names(data)})"
            )
        if self.requires_map and "lane" not in data.node_types:
            raise ValueError(
                "LaneGCN(input='map') is a map-based teacher and needs 'lane' nodes, "
                f"but the batch has none (scenes {scene_names(data)})"
            )

    def fuse_map(self, data: HeteroData, actors: Tensor, inputs: ActorInputs) -> Tensor:
        """Map net and A2M -> M2M -> M2A: the actor features ``[N, D]`` after M2A."""
        assert self.map_net is not None and self.a2m is not None
        assert self.m2m is not None and self.m2a is not None
        check_lane_edges(data)
        lanes = lane_nodes(data)
        edge_index, edge_type = lane_relations(data, self.num_scales, self.lateral_edges)
        relations = relation_edges(edge_index, edge_type, self.m2m.num_relations)
        nodes = self.map_net(lanes.ctr, lanes.feat, edge_index, edge_type, relations)
        batch, scenes = node_batch(data, "agent"), num_scenes(data)
        ok = inputs.current
        pos = inputs.position
        a2m = radius_edges(
            lanes.ctr, lanes.batch, pos, batch, self.actor2map_dist, scenes, source_mask=ok
        )
        empty = empty_context(lanes.batch, batch, scenes, ok)
        nodes = self.a2m(nodes, lanes.meta, actors, lanes.ctr, pos, a2m, empty)
        nodes = self.m2m(nodes, edge_index, edge_type, relations)
        m2a = radius_edges(pos, batch, lanes.ctr, lanes.batch, self.map2actor_dist, scenes, ok)
        empty = empty_context(batch, lanes.batch, scenes)
        return self.m2a(actors, nodes, pos, lanes.ctr, m2a, empty)

    def forward(self, data: HeteroData) -> dict[str, Tensor]:
        """Predict every agent's future; see the class docstring for the output."""
        self._check(data)
        inputs = actor_inputs(data)
        mask = inputs.current
        actors = self.tap_agent(self.actor_net(inputs.features), mask)
        if self.requires_map:
            actors = self.fuse_map(data, actors, inputs)
        actors = self.tap_map(actors, mask)
        batch, scenes = node_batch(data, "agent"), num_scenes(data)
        pos = inputs.position
        a2a = radius_edges(pos, batch, pos, batch, self.actor2actor_dist, scenes, mask, mask)
        empty = empty_context(batch, batch, scenes, mask)
        actors = self.tap_global(self.a2a(actors, None, pos, pos, a2a, empty), mask)
        offset, score, hidden = self.header(actors)
        hidden = self.tap_decoder_hidden(hidden, mask)
        n = offset.shape[0]
        loc = to_agent_frame(offset.reshape(n, -1, 2), data["agent"].heading).view(offset.shape)
        return {"loc": loc, "scale": torch.ones_like(loc), "pi": score}

    def prediction_loss(self, out: dict[str, Tensor], data: HeteroData) -> dict[str, Tensor]:
        """LaneGCN's loss of an output of :meth:`forward` on ``data``: smooth-L1 of the
        best mode and max-margin classification
        (:class:`~fokd_pyg.nn.lanegcn.loss.LaneGCNLoss`).

        Returns:
            ``{"loss", "cls", "reg"}`` scalars.
        """
        y, valid = agent_frame_targets(data)
        return self.loss(out, y, valid)
