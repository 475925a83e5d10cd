"""The official HiVT implementation as a same-run speed baseline (optional).

``bench_models.py --official PATH`` imports the modules of a checkout of
github.com/ZikangZhou/HiVT (commit 6876656; only its ``models/`` and ``utils.py``
are used, which need nothing beyond torch and PyG) and times them on the same graphs
as the library's HiVT. This file adapts inputs only: a
:class:`~fokd_pyg.graph.SceneGraph` becomes the official ``TemporalData`` (fully
connected agent edges per scene, lane-actor vectors relative to the agent at
``T_obs - 1``), built once outside the timed region as the official dataset does in
preprocessing.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["OfficialHiVT", "official_batch", "official_modules"]


def official_modules(path: str | Path) -> tuple[Any, Any]:
    """``(models, utils)`` modules of the official checkout at ``path``."""
    root = Path(path).resolve()
    if not (root / "models" / "local_encoder.py").exists() or not (root / "utils.py").exists():
        raise FileNotFoundError(
            f"{root} is not a checkout of github.com/ZikangZhou/HiVT "
            "(expected models/local_encoder.py and utils.py)"
        )
    sys.path.insert(0, str(root))
    try:
        models, utils = importlib.import_module("models"), importlib.import_module("utils")
    finally:
        sys.path.remove(str(root))
    _accept_is_causal(models.TemporalEncoderLayer)
    return models, utils


def _accept_is_causal(layer: type) -> None:
    """Newer ``nn.TransformerEncoder`` passes ``is_causal`` to its layers; the official
    layer (written for torch 1.x) does not take it. Accept and drop it (the official
    causal mask is passed explicitly), leaving the checkout's files untouched."""
    forward = layer.forward
    if "is_causal" in inspect.signature(forward).parameters:
        return

    def patched(
        self: nn.Module, src: Tensor, src_mask=None, src_key_padding_mask=None, is_causal=False
    ):  # noqa: ANN001, ANN202
        return forward(self, src, src_mask, src_key_padding_mask)

    layer.forward = patched


class OfficialHiVT(nn.Module):
    """Official local encoder, global interactor and MLP decoder (HiVT's defaults).

    ``forward(data) -> (y_hat [K, N, T_fut, 4], pi [N, K])`` as the official model.
    """

    def __init__(self, models: Any, embed_dim: int) -> None:
        super().__init__()
        self.local_encoder = models.LocalEncoder(20, 2, 2, embed_dim, 8, 0.1, 4, 50, False)
        self.global_interactor = models.GlobalInteractor(20, embed_dim, 2, 6, 8, 3, 0.1, True)
        self.decoder = models.MLPDecoder(embed_dim, embed_dim, 30, 6, True)

    def forward(self, data: Any) -> tuple[Tensor, Tensor]:
        angle = data["rotate_angles"]
        cos, sin = torch.cos(angle), torch.sin(angle)
        data["rotate_mat"] = torch.stack(
            [torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2
        )
        local = self.local_encoder(data=data)
        global_embed = self.global_interactor(data=data, local_embed=local)
        return self.decoder(local_embed=local, global_embed=global_embed)


def _fields(graph: Any) -> dict[str, Any]:
    agent, lane = graph["agent"], graph["lane"]
    num, t_obs = agent.num_nodes, agent.x.shape[1]
    positions = torch.zeros(num, agent.padding_mask.shape[1], 2)
    positions[:, :t_obs] = agent.pos
    pairs = torch.cartesian_prod(torch.arange(num), torch.arange(num))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]].t().contiguous()
    lane_actor = graph["lane", "to", "agent"].edge_index
    return {
        "x": agent.x.clone(),
        "positions": positions,
        "edge_index": pairs,
        "num_nodes": num,
        "padding_mask": agent.padding_mask.clone(),
        "bos_mask": agent.bos_mask.clone(),
        "rotate_angles": agent.heading.clone(),
        "lane_vectors": lane.vector.clone(),
        "is_intersections": lane.is_intersection.to(torch.uint8),
        "turn_directions": lane.turn_direction.to(torch.uint8),
        "traffic_controls": lane.traffic_control.to(torch.uint8),
        "lane_actor_index": lane_actor.clone(),
        "lane_actor_vectors": lane.position[lane_actor[0]] - agent.pos[lane_actor[1], t_obs - 1],
    }


def official_batch(utils: Any, graphs: list[Any]) -> Any:
    """One official ``TemporalData`` holding ``graphs`` (indices offset per scene)."""
    fields = [_fields(g) for g in graphs]
    agents = lanes = 0
    edges, lane_edges = [], []
    for f in fields:
        edges.append(f["edge_index"] + agents)
        lane_edges.append(f["lane_actor_index"] + torch.tensor([[lanes], [agents]]))
        agents += f["num_nodes"]
        lanes += f["lane_vectors"].shape[0]
    stacked = {
        key: torch.cat([f[key] for f in fields])
        for key in fields[0]
        if key not in ("edge_index", "lane_actor_index", "num_nodes")
    }
    return utils.TemporalData(
        y=None,
        edge_index=torch.cat(edges, 1),
        lane_actor_index=torch.cat(lane_edges, 1),
        num_nodes=agents,
        **stacked,
    )
