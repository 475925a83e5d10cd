"""TrackMLP: a small, fast reference backbone (smoke tests, CI runs, the DDP check).

Each agent's observed displacements, rotated into its own frame, go through an MLP
(tap ``agent``); the lane (teacher) or proxy (student) nodes linked to it are embedded
from their relative position and vector in the agent's frame and mean-aggregated over
the graph's edges (tap ``map``); the sum passes through a residual MLP (tap ``fusion``)
and a head gives ``K`` Laplace modes (tap ``decoder_hidden``: ``[N, K, D]``).

It follows the output protocol of :mod:`fokd_pyg.losses`; it is not a published model.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing

from fokd_pyg.nn.contract import Recipe
from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.taps import Tap

__all__ = ["TrackMLP"]


class _MeanContext(MessagePassing):
    """Mean over linked nodes of ``MLP([rel_pos, vector])`` in the agent's frame: ``[N, D]``."""

    def __init__(self, dim: int) -> None:
        super().__init__(aggr="mean")
        self.embed = nn.Sequential(nn.Linear(4, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(
        self, node_pos: Tensor, node_vec: Tensor, agent_pos: Tensor, heading: Tensor, edges: Tensor
    ) -> Tensor:
        """``node_pos/vec [M, 2]``, ``agent_pos [N, 2]``, ``heading [N]``, ``edges [2, E]``."""
        return self.propagate(
            edges,
            node=(torch.cat([node_pos, node_vec], -1), None),
            agent=(None, torch.cat([agent_pos, heading[:, None]], -1)),
            size=(node_pos.shape[0], agent_pos.shape[0]),
        )

    def message(self, node_j: Tensor, agent_i: Tensor) -> Tensor:
        rel = torch.stack([node_j[:, 0:2] - agent_i[:, 0:2], node_j[:, 2:4]], 1)  # [E, 2, 2]
        local = to_agent_frame(rel, agent_i[:, 2]).reshape(-1, 4)
        return self.embed(local)


class TrackMLP(nn.Module):
    """A minimal map/mapless predictor.

    Args:
        map_source: ``"lane"`` (map-based), ``"proxy"`` (mapless) or ``"none"``.
        embed_dim: Feature width ``D``.
        num_modes: Modes ``K``.
        historical_steps: Observed steps ``T_obs``.
        future_steps: Future steps ``T_fut``.
        dropout: Dropout on the fused feature.

    Taps: ``agent``, ``map``, ``fusion`` (``[N, D]``), ``decoder_hidden`` (``[N, K, D]``),
    masked to agents observed at the current step.
    """

    output_distribution = "laplace"
    distill_taps = ("agent", "map", "fusion")
    decoder_hidden_tap = "decoder_hidden"
    #: Not a published model: it borrows the HiVT paper's weights.
    paper_schedules = ("10,0.1@10", "1,0.1@10,0.01@20,0.001@40")
    recipes = {
        "default": Recipe(lr=5e-4, epochs=10, source="the demo's setting"),
        "paper": Recipe(lr=5e-4, epochs=64, source="HiVT's optimiser (no paper of its own)"),
    }

    def __init__(
        self,
        map_source: str = "lane",
        embed_dim: int = 32,
        num_modes: int = 6,
        historical_steps: int = 20,
        future_steps: int = 30,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        if map_source not in ("lane", "proxy", "none"):
            raise ValueError(f"map_source must be lane, proxy or none, got {map_source!r}")
        self.map_source = map_source
        self.num_modes, self.future_steps, self.embed_dim = num_modes, future_steps, embed_dim
        self.historical_steps = historical_steps
        self.history = nn.Sequential(
            nn.Linear(2 * historical_steps, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim)
        )
        self.context = _MeanContext(embed_dim) if map_source != "none" else None
        self.fuse = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.ReLU(), nn.Dropout(dropout))
        self.mode_embed = nn.Parameter(torch.randn(num_modes, embed_dim) * 0.1)
        self.hidden = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.ReLU())
        self.head = nn.Linear(embed_dim, future_steps * 4)
        self.logit = nn.Linear(embed_dim, 1)
        self.tap_agent, self.tap_map = Tap("agent"), Tap("map")
        self.tap_fusion, self.tap_decoder = Tap("fusion"), Tap("decoder_hidden")

    @property
    def requires_map(self) -> bool:
        return self.map_source == "lane"

    def forward(self, data: object) -> dict[str, Tensor]:
        agent = data["agent"]  # type: ignore[index]
        num_obs = agent.x.shape[1]
        mask = ~agent.padding_mask[:, num_obs - 1]
        local = to_agent_frame(agent.x, agent.heading)
        feat = self.tap_agent(self.history(local.flatten(1)), mask)
        if self.context is not None:
            store = self.map_source
            if store not in data.node_types:  # type: ignore[attr-defined]
                raise ValueError(
                    f"TrackMLP(map_source={store!r}) needs {store!r} nodes; the batch of "
                    f"scenes {getattr(data, 'scene_id', '?')} has none"
                )
            ctx = self.context(
                data[store].position,  # type: ignore[index]
                data[store].vector,  # type: ignore[index]
                agent.pos[:, num_obs - 1],
                agent.heading,
                data[store, "to", "agent"].edge_index,  # type: ignore[index]
            )
            feat = feat + self.tap_map(ctx, mask)
        fused = self.tap_fusion(feat + self.fuse(feat), mask)
        hidden = self.tap_decoder(self.hidden(fused[:, None] + self.mode_embed), mask)
        raw = self.head(hidden).view(-1, self.num_modes, self.future_steps, 4)
        loc = raw[..., :2].cumsum(dim=2)
        scale = nn.functional.elu(raw[..., 2:]) + 1.0 + 1e-3
        return {"loc": loc, "scale": scale, "pi": self.logit(hidden).squeeze(-1)}
