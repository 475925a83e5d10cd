"""TrackMLP: a small, fast reference backbone (the demo, smoke tests, CI runs, the DDP check).

Each agent's observed displacements, rotated into its own frame, go through an MLP
(tap ``agent``). The lane (teacher) or proxy (student) nodes linked to it are embedded
per edge from their position, direction and distance in the agent's frame plus a few
node attributes (lanes: junction, all-way stop, left or right turn; proxies: how long
ago, agent type), and pooled by multi-head attention whose queries come from the
agent's own history (tap ``map``), so that an agent picks the lanes its motion leads
to. The map-based model also reads the lane routes ahead of each agent
(:func:`lane_routes`: the lanes it may be on and its choices at the next junction),
each embedded from its points in the agent's frame; their mean joins the ``map`` tap
and mode ``k`` adds route ``k mod routes``, so that a mode can follow a lane. The sum
passes through a residual MLP (tap ``fusion``) and a head gives ``K`` Laplace modes (tap
``decoder_hidden``: ``[N, K, D]``).

It follows the output protocol of :mod:`fokd_pyg.losses`; it is not a published model.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import softmax

from fokd_pyg.nn.contract import MAP_NODES, Recipe, check_input
from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.taps import Tap

__all__ = ["TrackMLP", "lane_routes", "node_attributes"]

#: Per-node attributes the map attention reads besides geometry.
NODE_ATTRIBUTES = 4


def node_attributes(data: object, store: str, historical_steps: int) -> Tensor:
    """``[M, 4]`` float attributes of the ``store`` nodes.

    Lanes: ``is_intersection``, ``traffic_control``, left turn, right turn (the sign of
    ``turn_direction``). Proxies: age (steps before the current one over ``historical_steps``),
    then one-hot vehicle, pedestrian, cyclist. Zeros where the batch lacks a field.
    """
    nodes = data[store]  # type: ignore[index]
    count = nodes.position.shape[0]
    zeros = nodes.position.new_zeros(count)

    def field(name: str) -> Tensor | None:
        return getattr(nodes, name, None)

    if store == "lane":
        inter, control, turn = (
            field(name) for name in ("is_intersection", "traffic_control", "turn_direction")
        )
        cols = [
            inter.float() if inter is not None else zeros,
            control.float() if control is not None else zeros,
            (turn > 0).float() if turn is not None else zeros,
            (turn < 0).float() if turn is not None else zeros,
        ]
    else:
        step, kind = field("time_step"), field("agent_type")
        age = (
            (historical_steps - 1 - step).float() / historical_steps if step is not None else zeros
        )
        cols = [age] + [(kind == k).float() if kind is not None else zeros for k in (0, 1, 2)]
    return torch.stack(cols, dim=1)


class _MapAttention(MessagePassing):
    """Agent-queried multi-head attention over linked nodes ahead of the agent.

    Every edge ``e = (j -> i)`` is put in agent ``i``'s frame (``rel_pos``, ``vector``);
    edges to nodes more than ``behind`` metres behind the agent, or pointing more than
    120 degrees away from its heading (oncoming lanes and traffic), are dropped: they
    say little about where the agent goes and cost most of the time. On the rest,
    ``h_e = MLP([rel_pos, vector, |rel_pos| / 50, attr_j])``, and per head
    ``alpha_e = softmax_{e -> i}(q_i . k_e / sqrt(d))`` with ``q_i = W_q f_i`` from the
    agent's feature ``f_i`` and ``k_e = W_k h_e``; output ``W_o sum_e alpha_e W_v h_e``
    ``[N, D]`` (``W_o``'s bias alone for agents with no edge left).
    """

    def __init__(self, dim: int, heads: int, behind: float = 10.0) -> None:
        super().__init__(aggr="add", node_dim=0)
        if dim % heads:
            raise ValueError(f"embed_dim {dim} is not divisible by heads {heads}")
        self.heads, self.head_dim, self.behind = heads, dim // heads, behind
        self.embed = nn.Sequential(nn.Linear(5 + NODE_ATTRIBUTES, dim), nn.ReLU())
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(
        self,
        node_pos: Tensor,
        node_vec: Tensor,
        node_attr: Tensor,
        agent_pos: Tensor,
        heading: Tensor,
        agent_feat: Tensor,
        edges: Tensor,
    ) -> Tensor:
        """``node_pos/vec [M, 2]``, ``node_attr [M, A]``, ``agent_pos [N, 2]``,
        ``heading [N]``, ``agent_feat [N, D]``, ``edges [2, E]`` (node, agent)."""
        src, dst = edges
        if src.numel() == 0:  # no linked node in the whole batch
            return self.out(agent_feat.new_zeros(agent_feat.shape[0], self.heads * self.head_dim))
        rel = torch.stack([node_pos[src] - agent_pos[dst], node_vec[src]], 1)  # [E, 2, 2]
        local = to_agent_frame(rel, heading[dst])
        length = local[:, 1].norm(dim=-1)
        facing = (local[:, 1, 0] > -0.5 * length) | (length < 1e-3)
        keep = (local[:, 0, 0] > -self.behind) & facing
        local = local[keep].reshape(-1, 4)
        dist = local[:, 0:2].norm(dim=-1, keepdim=True) / 50.0
        edge_attr = torch.cat([local, dist, node_attr[src[keep]]], -1)
        query = self.query(agent_feat).view(-1, self.heads, self.head_dim)
        pooled = self.propagate(
            edges[:, keep],
            edge_attr=edge_attr,
            query=(None, query),
            size=(node_pos.shape[0], agent_pos.shape[0]),
        )
        return self.out(pooled.reshape(-1, self.heads * self.head_dim))

    def message(
        self,
        edge_attr: Tensor,
        query_i: Tensor,
        index: Tensor,
        ptr: Tensor | None,
        size_i: int | None,
    ) -> Tensor:
        h = self.embed(edge_attr)  # [E, D]
        key, value = self.key_value(h).view(-1, 2, self.heads, self.head_dim).unbind(1)
        score = (query_i * key).sum(-1) / math.sqrt(self.head_dim)  # [E, H]
        alpha = softmax(score, index, ptr, size_i)
        return alpha[..., None] * value  # [E, H, d]


def _group_rank(group: Tensor, score: Tensor) -> tuple[Tensor, Tensor]:
    """``(order, rank)``: indices sorting by ``(group, score)`` and each sorted entry's
    rank within its group (0 for the smallest score)."""
    by_score = torch.argsort(score, stable=True)
    order = by_score[torch.argsort(group[by_score], stable=True)]
    sorted_group = group[order]
    new = torch.ones_like(sorted_group, dtype=torch.bool)
    new[1:] = sorted_group[1:] != sorted_group[:-1]
    starts = torch.cummax(torch.where(new, torch.arange(new.numel(), device=new.device), 0), 0)
    return order, torch.arange(new.numel(), device=new.device) - starts.values


def lane_routes(
    data: object,
    agent_pos: Tensor,
    heading: Tensor,
    branches: int,
    steps: int,
    max_distance: float = 3.0,
    max_angle: float = 45.0,
) -> tuple[Tensor, Tensor]:
    """The lane routes ahead of every agent, read from the batch's lane graph.

    An agent's *start candidates* are the lanes with a segment linked to it within
    ``max_distance`` metres (point-to-segment) of its current position
    (``agent_pos [N, 2]``, scene frame) and within ``max_angle`` degrees of its
    ``heading [N]``, best first (distance plus ``1 - cos`` of the angle; one segment per
    lane), ``c`` of them (at most ``branches``). Route ``b`` starts on candidate
    ``min(b, c - 1)`` and follows the successor edges for ``steps`` segments, taking at
    the first segment with several successors successor ``max(0, b - c + 1)`` (the
    first at later ones). So an agent's routes are the overlapping lanes it may be on
    (the connectors at a junction's entry) and its lane choices at the next junction.
    Route ``b`` exists when ``b < c`` or that junction has more than ``b - c + 1``
    successors.

    Returns:
        ``(points [N, B, steps, 2], valid [N, B])``: the segment start points along each
        route in the agent's frame (a route that ends repeats its last point; a route
        that does not exist is zero), and which routes exist (none for an agent off the
        lanes).
    """
    num = agent_pos.shape[0]
    lane = data["lane"]  # type: ignore[index]
    seg_pos, seg_vec = lane.position, lane.vector
    device = agent_pos.device
    points = agent_pos.new_zeros(num, branches, steps, 2)
    valid = torch.zeros(num, branches, dtype=torch.bool, device=device)
    src, dst = data["lane", "to", "agent"].edge_index  # type: ignore[index]
    if src.numel() == 0:
        return points, valid
    rel = agent_pos[dst] - seg_pos[src]
    vec = seg_vec[src]
    sq = (vec * vec).sum(-1).clamp_min(1e-6)
    t = ((rel * vec).sum(-1) / sq).clamp(0.0, 1.0)
    dist = (rel - t[:, None] * vec).norm(dim=-1)
    cos = (vec[:, 0] * heading[dst].cos() + vec[:, 1] * heading[dst].sin()) / sq.sqrt()
    ok = (dist < max_distance) & (cos > math.cos(math.radians(max_angle)))
    seg, agent, score = src[ok], dst[ok], (dist + 1.0 - cos)[ok]
    num_seg = seg_pos.shape[0]
    start = torch.full((num + 1, branches), num_seg, dtype=torch.long, device=device)
    if seg.numel():
        # one candidate per (agent, lane): its best segment; then the best lanes per agent
        lane_id = lane.lane_id[seg]
        order, rank = _group_rank(agent * (int(lane_id.max()) + 1) + lane_id, score)
        best = order[rank == 0]
        order, rank = _group_rank(agent[best], score[best])
        chosen = best[order[rank < branches]]
        start[agent[chosen], rank[rank < branches]] = seg[chosen]
    start = start[:num]
    count = (start < num_seg).sum(1)  # c per agent
    branch = torch.arange(branches, device=device).expand(num, branches)
    cur = torch.gather(start, 1, torch.minimum(branch, (count - 1).clamp_min(0)[:, None]))
    fork_branch = (branch - count[:, None] + 1).clamp_min(0)
    # successor table [L + 1, B] (-1 padded; row L is "no segment") and out-degrees
    s_src, s_dst = data["lane", "successor", "lane"].edge_index  # type: ignore[index]
    order, rank = _group_rank(s_src, torch.zeros_like(s_src, dtype=torch.float))
    table = torch.full((num_seg + 1, branches), -1, dtype=torch.long, device=device)
    keep = rank < branches
    table[s_src[order[keep]], rank[keep]] = s_dst[order[keep]]
    degree = torch.bincount(s_src, minlength=num_seg + 1)
    split = torch.zeros(num, branches, dtype=torch.bool, device=device)
    exists = branch < count[:, None]
    pos_table = torch.cat([seg_pos, seg_pos.new_zeros(1, 2)])
    last = pos_table[cur]
    for k in range(steps):
        points[:, :, k] = last
        deg = degree[cur]
        fork = ~split & (deg > 1)
        exists = exists | (fork & (deg > fork_branch))
        col = torch.where(fork, torch.minimum(fork_branch, deg - 1), 0)
        nxt = table[cur, col]
        split = split | fork
        moved = nxt >= 0
        cur = torch.where(moved, nxt, cur)
        last = torch.where(moved[..., None], pos_table[cur], last)
    valid = exists & (count > 0)[:, None]
    local = to_agent_frame(points - agent_pos[:, None, None], heading)
    return local * valid[..., None, None], valid


class TrackMLP(nn.Module):
    """A minimal map/mapless predictor.

    Args:
        input: ``"map"`` (map-based: attends to lanes and reads lane routes) or
            ``"mapless"`` (attends to the tracks' proxy nodes).
        context: Attend to map nodes at all (False: the track history alone).
        embed_dim: Feature width ``D``.
        num_modes: Modes ``K``.
        historical_steps: Observed steps ``T_obs``.
        future_steps: Future steps ``T_fut``.
        dropout: Dropout on the fused feature.
        heads: Attention heads of the map context (divides ``embed_dim``).
        routes: Lane routes per agent (:func:`lane_routes`) the map-based model reads;
            0 for none. Mode ``k`` of an agent sees route ``k mod routes``, so that a mode
            can follow a lane choice; their mean joins the ``map`` tap.
        route_steps: Segments along each route.

    Taps: ``agent``, ``map``, ``fusion`` (``[N, D]``), ``decoder_hidden`` (``[N, K, D]``),
    masked to agents observed at the current step.
    """

    output_distribution = "laplace"
    #: The map variant follows the successor edges along its lane.
    reads_lane_edges = True
    distill_taps = ("agent", "map", "fusion")
    decoder_hidden_tap = "decoder_hidden"
    #: Not a published model: it borrows the HiVT paper's weights (its own are in
    #: ``recipes["default"]``).
    paper_schedules = ("10,0.1@10", "1,0.1@10,0.01@20,0.001@40")
    recipes = {
        "default": Recipe(
            lr=5e-3,
            epochs=12,
            lambda_fd="0.1",
            lambda_od="0.1",
            distill={"mode_matching": "winner"},
            source="the library's own, fixed for the demo on a tuning split of the synthetic town",
        ),
        "paper": Recipe(lr=5e-4, epochs=64, source="HiVT's optimiser (no paper of its own)"),
    }

    def __init__(
        self,
        input: str = "map",
        embed_dim: int = 32,
        num_modes: int = 6,
        historical_steps: int = 20,
        future_steps: int = 30,
        dropout: float = 0.1,
        heads: int = 4,
        routes: int = 3,
        route_steps: int = 32,
        context: bool = True,
    ) -> None:
        super().__init__()
        self.input = check_input(input, "TrackMLP")
        #: The node type the map context attends to (``lane`` or ``proxy``).
        self.map_nodes = MAP_NODES[input]
        self.num_modes, self.future_steps, self.embed_dim = num_modes, future_steps, embed_dim
        self.historical_steps = historical_steps
        self.history = nn.Sequential(
            nn.Linear(2 * historical_steps, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim)
        )
        self.context = _MapAttention(embed_dim, heads) if context else None
        self.routes = routes if input == "map" else 0
        self.route_steps = route_steps
        self.route_encoder = (
            nn.Sequential(
                nn.Linear(2 * len(range(1, route_steps, 2)), embed_dim),
                nn.ReLU(),
                nn.Linear(embed_dim, embed_dim),
            )
            if self.routes
            else None
        )
        self.fuse = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.ReLU(), nn.Dropout(dropout))
        self.mode_embed = nn.Parameter(torch.randn(num_modes, embed_dim) * 0.1)
        self.hidden = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.ReLU())
        self.head = nn.Linear(embed_dim, future_steps * 4)
        self.logit = nn.Linear(embed_dim, 1)
        self.tap_agent, self.tap_map = Tap("agent"), Tap("map")
        self.tap_fusion, self.tap_decoder = Tap("fusion"), Tap("decoder_hidden")

    @property
    def requires_map(self) -> bool:
        return self.input == "map"

    def forward(self, data: object) -> dict[str, Tensor]:
        agent = data["agent"]  # type: ignore[index]
        historical_steps = agent.x.shape[1]
        mask = ~agent.padding_mask[:, historical_steps - 1]
        local = to_agent_frame(agent.x, agent.heading)
        feat = self.tap_agent(self.history(local.flatten(1)), mask)
        mode_route = None
        if self.context is not None:
            store = self.map_nodes
            if store not in data.node_types:  # type: ignore[attr-defined]
                raise ValueError(
                    f"TrackMLP(input={self.input!r}) needs {store!r} nodes; the batch of "
                    f"scenes {getattr(data, 'scene_id', '?')} has none"
                )
            ctx = self.context(
                data[store].position,  # type: ignore[index]
                data[store].vector,  # type: ignore[index]
                node_attributes(data, store, historical_steps),
                agent.pos[:, historical_steps - 1],
                agent.heading,
                feat,
                data[store, "to", "agent"].edge_index,  # type: ignore[index]
            )
            if self.route_encoder is not None:
                points, valid = lane_routes(
                    data,
                    agent.pos[:, historical_steps - 1],
                    agent.heading,
                    self.routes,
                    self.route_steps,
                )
                # every other point (about 4 m apart), in units of 10 m
                emb = self.route_encoder(points[:, :, 1::2].flatten(2) / 10.0)
                emb = emb * valid[..., None]
                ctx = ctx + emb.sum(1) / valid.sum(1, keepdim=True).clamp_min(1)
                index = torch.arange(self.num_modes, device=emb.device) % self.routes
                mode_route = emb[:, index]
            feat = feat + self.tap_map(ctx, mask)
        fused = self.tap_fusion(feat + self.fuse(feat), mask)
        modes = fused[:, None] + self.mode_embed
        if self.context is not None and mode_route is not None:
            modes = modes + mode_route
        hidden = self.tap_decoder(self.hidden(modes), mask)
        raw = self.head(hidden).view(-1, self.num_modes, self.future_steps, 4)
        loc = raw[..., :2].cumsum(dim=2)
        scale = nn.functional.elu(raw[..., 2:]) + 1.0 + 1e-3
        return {"loc": loc, "scale": scale, "pi": self.logit(hidden).squeeze(-1)}
