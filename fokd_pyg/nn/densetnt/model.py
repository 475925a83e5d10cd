"""DenseTNT (Gu et al., ICCV 2021) on PyG: the map-based, goal-based teacher."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.nn.contract import Recipe
from fokd_pyg.nn.densetnt.decoder import GoalDecoder
from fokd_pyg.nn.densetnt.encoder import DenseTNTEncoder, EncoderOutput
from fokd_pyg.nn.densetnt.goal_set import cell_samples, hit_mass, optimise_goal_sets
from fokd_pyg.nn.densetnt.goals import dense_grid, nucleus, sparse_goals
from fokd_pyg.nn.densetnt.vectors import focal_frame, focal_index
from fokd_pyg.nn.frames import rotate_into, to_agent_frame
from fokd_pyg.nn.taps import Tap
from fokd_pyg.nn.vectornet.polylines import scene_ids

__all__ = ["OBJECTIVES", "PAPER_SCHEDULES", "RECIPES", "DenseTNT"]

#: Goal-set objectives: the miss-rate ratio ``r`` of the expected error.
OBJECTIVES = {"miss_rate": 1.0, "min_fde": 0.0}
#: FOKD's weights for the VectorNet row (a goal-based teacher): lambda_fd 1 and lambda_od 50, both
#: 0.1 from epoch 10.
PAPER_SCHEDULES = ("1,0.1@10", "50,0.1@10")
RECIPES = {
    "default": Recipe(
        lr=1e-3,
        epochs=16,
        source="the official settings (not yet measured at this library's scale)",
    ),
    "paper": Recipe(
        lr=1e-3,
        epochs=16,
        source="official DenseTNT: Adam 1e-3, 16 epochs (its x0.3 decay every 5 epochs "
        "is not reproduced)",
    ),
}


@dataclass
class _Scene:
    """One target agent's decoding (focal frame)."""

    agent: int
    context: Tensor  # [E, D]
    lane_log_prob: Tensor  # [L]
    goals: Tensor  # [G, 2] dense goals
    goal_log_prob: Tensor  # [G]


class DenseTNT(nn.Module):
    """DenseTNT with FOKD's equivalent agent / map features; predicts each scene's focal
    agent from a dense goal heat map.

    Encoder (:class:`.DenseTNTEncoder`): polyline subgraph, A2L, two-head global graph.
    Decoder (:class:`.GoalDecoder`), per focal agent: lane scoring and the nucleus of
    lanes holding 95 % of the probability; sparse goals on the lanes
    (:func:`.sparse_goals`) scored; the 150 best expanded to a 5 x 5 grid at 1 m
    (:func:`.dense_grid`) and, with the sparse goals, scored again (log-softmax over the
    dense set); ``K`` goals chosen by :func:`.optimise_goal_sets` (evaluation, one agent
    at a time, each from the same seed; the ``K`` most probable goals in training mode or
    with ``goal_search=False``); a trajectory completed to each goal, whose
    last point is set to the goal. Everything is in the focal frame (origin at the focal
    agent, its direction along +y).

    Parameters (``hidden_dim=128``, ``future_steps=30``): 687,166 = the official
    Argoverse 1 configuration's 1,052,225 less the 365,059 of modules it builds but never
    runs: ``point_level_sub_graph.layers_3``, ``point_level_sub_graph.layers_4``,
    ``point_level_cross_attention``, ``laneGCN_L2L``, ``laneGCN_L2A``,
    ``decoder.decoder`` and ``decoder.goals_2D_decoder``. Of them, encoder 281,984
    (subgraph 182,912, A2L 49,536, global graph 49,536) and decoder 405,182.
    ``decoder.goals_2D_mlps`` (34,176) gets no gradient (as the official code, which
    detaches it).

    Input: a :class:`~fokd_pyg.graph.SceneGraph` or a batch (never modified). Output
    ``dict`` (``N`` agents, ``B`` scenes, ``G`` goals):

    * ``loc [N, K, T, 2]``: the completed trajectories of every focal agent, in its own
      frame (other agents' rows: zeros);
    * ``scale [N, K, T, 2]``: ones (the heat map, not a per-step law, carries the
      teacher's uncertainty);
    * ``pi [N, K]``: log of the heat-map mass within 2 m of each goal;
    * ``goal [G, 2]``: the dense goals, focal frame (the goal frame of
      :mod:`fokd_pyg.distill.goal_heatmap`);
    * ``goal_log_prob [G]``: their log-probabilities (each agent's sum to one);
    * ``goal_agent [G]`` / ``goal_batch [G]``: agent (row) and scene of every goal;
    * ``goal_frame [N, 3]``: origin and angle of each agent's goal frame in its own
      frame (``(0, 0, angle)`` for a focal agent);
    * ``target_mask [N]``: the focal agents.

    A scene without lanes in range gives its focal agent no goals and a standing
    trajectory.

    Taps (masks ``[N]``: agent observed at ``T_obs - 1``): ``agent``, ``map``,
    ``fusion`` (``[N, D]``, the global graph's ``f_e_a``, ``f_e_m``, ``f_global``, heads
    concatenated) and ``decoder_hidden`` (``[N, K, D]``: the completion head's hidden
    feature, zero outside the focal agents).

    Args:
        input: ``"map"`` (this teacher; the registry's ``"mapless"`` builds
            :class:`~fokd_pyg.nn.densetnt.student.MaplessDenseTNT`).
        hidden_dim: ``D`` (128).
        num_modes: ``K`` (6).
        future_steps: ``T_fut`` (30).
        historical_steps: ``T_obs`` (20), checked against the data.
        depth: Subgraph attention layers (3).
        official_padding: Reproduce the official subgraph padding (see
            :mod:`.subgraph`, :mod:`.encoder`); parity holds at batch size 1.
        max_lane_segments: Segments of one lane polyline (9).
        map_range: Half side of the lane box around the focal agent (50 m).
        lane_threshold: Nucleus of the lane scores (0.95).
        top_sparse: Sparse goals expanded to the dense grid (150).
        objective: ``"miss_rate"`` or ``"min_fde"``: what the goal set minimises.
        optimiser_steps: Steps of every restart of the goal-set search.
        restarts: Restarts of the search (8).
        seed: Seed of the search (every forward starts from it).
        goal_search: False skips the search in evaluation too: the ``K`` most probable
            goals, as in training (goal KD reads only the heat map, so the teacher cache
            builds without it; a plain attribute, may be changed at any time).
    """

    output_distribution = "goal_heatmap"
    distill_taps = ("agent", "map", "fusion")
    decoder_hidden_tap = "decoder_hidden"
    paper_schedules = PAPER_SCHEDULES
    recipes = RECIPES

    def __init__(
        self,
        input: str = "map",
        hidden_dim: int = 128,
        num_modes: int = 6,
        future_steps: int = 30,
        historical_steps: int = 20,
        depth: int = 3,
        official_padding: bool = False,
        max_lane_segments: int = 9,
        map_range: float | None = 50.0,
        lane_threshold: float = 0.95,
        top_sparse: int = 150,
        objective: str = "miss_rate",
        optimiser_steps: int = 1000,
        restarts: int = 8,
        seed: int = 0,
        goal_search: bool = True,
    ) -> None:
        super().__init__()
        if input != "map":
            raise ValueError(
                f"DenseTNT is the map-based teacher (input='map'), got {input!r}; "
                "the mapless student is MaplessDenseTNT"
            )
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {tuple(OBJECTIVES)}, got {objective!r}")
        self.hidden_dim, self.num_modes = hidden_dim, num_modes
        self.future_steps, self.historical_steps = future_steps, historical_steps
        self.lane_threshold, self.top_sparse = lane_threshold, top_sparse
        self.objective, self.optimiser_steps, self.restarts = objective, optimiser_steps, restarts
        self.seed, self.goal_search = seed, goal_search
        self.encoder = DenseTNTEncoder(
            hidden_dim, depth, True, official_padding, max_lane_segments, map_range
        )
        self.decoder = GoalDecoder(hidden_dim, future_steps)
        self.tap_agent, self.tap_map, self.tap_fusion = Tap("agent"), Tap("map"), Tap("fusion")
        self.tap_decoder_hidden = Tap("decoder_hidden")

    @property
    def requires_map(self) -> bool:
        return True

    def set_objective(self, objective: str) -> None:
        """Choose the evaluation goal sets by ``objective`` from now on: ``"miss_rate"``
        (the expected miss rate) or ``"min_fde"`` (the expected minFDE); the weights are
        unchanged (``fokd eval --goal-objective``).

        Raises:
            ValueError: naming the objectives, for any other value.
        """
        if objective not in OBJECTIVES:
            raise ValueError(
                f"goal objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}"
            )
        self.objective = objective

    # ------------------------------------------------------------------ decoding
    def _check(self, data: HeteroData) -> None:
        agent = data["agent"]
        if agent.x.shape[1] != self.historical_steps:
            raise ValueError(
                f"DenseTNT(historical_steps={self.historical_steps}) got agent.x with "
                f"{agent.x.shape[1]} observed steps (scenes {scene_ids(data)})"
            )
        if "y" in agent and agent.y.shape[1] != self.future_steps:
            raise ValueError(
                f"DenseTNT(future_steps={self.future_steps}) got agent.y with "
                f"{agent.y.shape[1]} future steps (scenes {scene_ids(data)})"
            )

    def _decode(self, enc: EncoderOutput, focal: Tensor) -> list[_Scene | None]:
        """Lane and goal scores of every scene's focal agent (None: no lanes)."""
        assert enc.lanes is not None and enc.lane is not None and enc.lane_states is not None
        lanes = enc.lanes
        goals, goal_scene = sparse_goals(lanes.points, lanes.point_mask, lanes.batch)
        fused = enc.graph.global_feature
        out: list[_Scene | None] = []
        for b, agent in enumerate(focal.tolist()):
            in_scene = lanes.batch == b
            sparse = goals[goal_scene == b]
            if not bool(in_scene.any()) or sparse.shape[0] == 0:
                out.append(None)
                continue
            context = torch.cat([enc.agent[enc.agent_batch == b], enc.lane[in_scene]])
            a = fused[agent]
            states = enc.lane_states[in_scene]
            lane_lp = self.decoder.lane_log_prob(a, states, context)
            chosen = states[nucleus(lane_lp, self.lane_threshold)]
            sparse_lp = self.decoder.goal_log_prob(sparse, a, context, chosen)
            best = torch.topk(sparse_lp, min(self.top_sparse, sparse.shape[0])).indices
            dense = torch.cat([dense_grid(sparse[best]), sparse])
            dense_lp = self.decoder.goal_log_prob(dense, a, context, chosen)
            out.append(_Scene(agent, context, lane_lp, dense, dense_lp))
        return out

    def _select(self, scenes: list[_Scene]) -> tuple[Tensor, Tensor]:
        """``K`` goals ``[B', K, 2]`` and their hit mass ``[B', K]`` of the decoded scenes."""
        samples = [cell_samples(s.goals, s.goal_log_prob.exp()) for s in scenes]
        if self.training or not self.goal_search:  # the K most probable goals
            width = max(p.shape[0] for p, _ in samples)
            points = torch.stack([F.pad(p, (0, 0, 0, width - p.shape[0])) for p, _ in samples])
            weights = torch.stack([F.pad(w, (0, width - w.shape[0])) for _, w in samples])
            goals = torch.stack([_top_goals(s, self.num_modes) for s in scenes])
            return goals, hit_mass(goals, points, weights)
        found = [self._search(s, p, w) for s, (p, w) in zip(scenes, samples)]
        return torch.stack([g for g, _ in found]), torch.stack([h for _, h in found])

    def _search(self, scene: _Scene, points: Tensor, weights: Tensor) -> tuple[Tensor, Tensor]:
        """One agent's goal set ``[K, 2]`` and hit mass ``[K]`` (:func:`.optimise_goal_sets`
        on its own cell samples ``points [S, 2]``, ``weights [S]``, from a generator seeded
        with ``seed``): one agent at a time, since a batched search pads every agent to the
        largest heat map, and the result does not depend on the rest of the batch."""
        kept = scene.goals[scene.goal_log_prob.exp() >= 1e-3]
        if not kept.shape[0]:
            kept = scene.goals[scene.goal_log_prob.argmax()][None]
        mask = torch.ones(1, kept.shape[0], dtype=torch.bool, device=kept.device)
        goals, hit, _ = optimise_goal_sets(
            points[None],
            weights[None],
            kept[None],
            mask,
            self.num_modes,
            OBJECTIVES[self.objective],
            self.optimiser_steps,
            self.restarts,
            torch.Generator().manual_seed(self.seed),
        )
        return goals[0], hit[0]

    # ------------------------------------------------------------------ forward
    def _run(
        self, data: HeteroData
    ) -> tuple[dict[str, Tensor], EncoderOutput, list[_Scene | None], tuple[Tensor, Tensor]]:
        self._check(data)
        agent = data["agent"]
        num = agent.num_nodes
        frame = focal_frame(data)
        enc = self.encoder(data, frame)
        mask = ~agent.padding_mask[:, self.historical_steps - 1]
        self.tap_agent(enc.graph.agent_feature, mask)
        self.tap_map(enc.graph.map_feature, mask)
        self.tap_fusion(enc.graph.global_feature, mask)
        focal = focal_index(data)
        scenes = self._decode(enc, focal)
        ref = enc.agent
        loc = ref.new_zeros(num, self.num_modes, self.future_steps, 2)
        pi = ref.new_zeros(num, self.num_modes)
        hidden = ref.new_zeros(num, self.num_modes, self.hidden_dim)
        decoded = [s for s in scenes if s is not None]
        rows = torch.tensor([s.agent for s in decoded], dtype=torch.long, device=ref.device)
        if decoded:
            goals, hit = self._select(decoded)
            trajectories, hiddens = [], []
            for s, g in zip(decoded, goals):
                store: list[Tensor] = []
                traj = self.decoder.complete(
                    g, enc.graph.global_feature[s.agent], s.context, hidden=store
                )
                trajectories.append(torch.cat([traj[:, :-1], g.unsqueeze(1)], 1))
                hiddens.append(store[0])
            loc = loc.index_put((rows,), torch.stack(trajectories))
            pi = pi.index_put((rows,), torch.log(hit.clamp_min(1e-9)))
            hidden = hidden.index_put((rows,), torch.stack(hiddens))
        target = torch.zeros(num, dtype=torch.bool, device=ref.device)
        target[focal] = True
        self.tap_decoder_hidden(hidden, target)
        angle = frame[1][enc.agent_batch]  # focal frame's +x in the scene frame
        turn = agent.heading - angle  # the agent frame's +x in the focal frame
        loc = to_agent_frame(loc.reshape(num, -1, 2), turn).view(loc.shape)
        goal_frame = ref.new_zeros(num, 3)
        goal_frame[:, 2] = -turn
        count = [s.goals.shape[0] for s in decoded]
        goal_agent = torch.repeat_interleave(
            rows, torch.tensor(count, dtype=torch.long, device=ref.device)
        )
        out = {
            "loc": loc,
            "scale": torch.ones_like(loc),
            "pi": pi,
            "goal": torch.cat([s.goals for s in decoded]) if decoded else ref.new_zeros(0, 2),
            "goal_log_prob": (
                torch.cat([s.goal_log_prob for s in decoded]) if decoded else ref.new_zeros(0)
            ),
            "goal_agent": goal_agent,
            "goal_batch": enc.agent_batch[goal_agent],
            "goal_frame": goal_frame,
            "target_mask": target,
        }
        return out, enc, scenes, frame

    def forward(self, data: HeteroData) -> dict[str, Tensor]:
        """Predict every scene's focal agent; see the class docstring for the output."""
        return self._run(data)[0]

    # ------------------------------------------------------------------ training
    def training_loss(self, data: HeteroData) -> dict[str, Tensor]:
        """DenseTNT's loss on a batch with futures, averaged over the scenes whose focal
        agent has a valid future step and lanes: lane NLL (the lane nearest to the goal,
        the last valid future position) + dense-goal NLL (the nearest dense goal) +
        smooth-L1 of the completion from the true goal (mean over steps and axes, invalid
        steps zero, as the official code).

        Returns:
            ``{"loss", "lane", "goal", "completion"}`` scalars.
        """
        out, enc, scenes, frame = self._run(data)
        agent = data["agent"]
        t_obs = self.historical_steps
        valid = ~agent.padding_mask[:, t_obs : t_obs + self.future_steps]
        parts: dict[str, list[Tensor]] = {"lane": [], "goal": [], "completion": []}
        assert enc.lanes is not None
        for b, s in enumerate(scenes):
            if s is None or not bool(valid[s.agent].any()):
                continue
            last = int(valid[s.agent].nonzero().max())
            cos, sin = torch.cos(frame[1][b]), torch.sin(frame[1][b])
            future = rotate_into(
                agent.y[s.agent], cos.expand(self.future_steps), sin.expand(self.future_steps)
            )
            goal = future[last]
            in_scene = enc.lanes.batch == b
            pts, pmask = enc.lanes.points[in_scene], enc.lanes.point_mask[in_scene]
            dist = (pts - goal).norm(dim=-1).masked_fill(~pmask, float("inf")).amin(-1)
            parts["lane"].append(-s.lane_log_prob[dist.argmin()])
            parts["goal"].append(-s.goal_log_prob[(s.goals - goal).norm(dim=-1).argmin()])
            traj = self.decoder.complete(
                goal[None], enc.graph.global_feature[s.agent], s.context, detach=True
            )[0]
            err = F.smooth_l1_loss(traj, future, reduction="none") * valid[s.agent, :, None]
            parts["completion"].append(err.mean())
        zero = enc.graph.global_feature.sum() * 0.0
        losses = {k: torch.stack(v).mean() if v else zero for k, v in parts.items()}
        losses["loss"] = losses["lane"] + losses["goal"] + losses["completion"]
        return losses

    def targets(self, data: HeteroData) -> tuple[Tensor, Tensor]:
        """``(y [N, T_fut, 2], valid [N, T_fut])`` in the agents' frames, valid only for
        the focal agents (the ones DenseTNT predicts)."""
        y, valid = agent_frame_targets(data)
        focal = torch.zeros(valid.shape[0], dtype=torch.bool, device=valid.device)
        focal[focal_index(data)] = True
        return y, valid & focal.unsqueeze(-1)


def _top_goals(scene: _Scene, k: int) -> Tensor:
    """The ``k`` most probable goals ``[k, 2]`` (the best repeated when fewer)."""
    order = torch.argsort(scene.goal_log_prob, descending=True)
    if order.numel() < k:
        order = torch.cat([order, order[:1].repeat(k - order.numel())])
    return scene.goals[order[:k]]
