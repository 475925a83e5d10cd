"""Predictions of a trained model on one scene, back in the world frame."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.frames import from_agent_frame
from fokd_pyg.scene import Scene

__all__ = ["focal_prediction", "run_name"]


def run_name(config: Any) -> str:
    """``teacher`` (map input), ``FOKD`` (a distilled student) or ``mapless``."""
    if getattr(config, "distill", None):
        return "FOKD"
    return "teacher" if config.input == "map" else "mapless"


@torch.no_grad()
def focal_prediction(model: nn.Module, scene: Scene, config: Any) -> tuple[np.ndarray, np.ndarray]:
    """The focal agent's modes ``[K, T_fut, 2]`` in the scene's world frame and their
    probabilities ``[K]``."""
    graph = build_graph(scene, radius=config.radius, proxy_stride=config.proxy_stride)
    model.eval()
    out = model(graph)
    agent = graph["agent"]
    focal = int(agent.focal_index)
    cur = agent.pos.shape[1] - 1
    loc = from_agent_frame(out["loc"][focal : focal + 1], agent.heading[focal : focal + 1])[0]
    scene_xy = loc + agent.pos[focal, cur]  # [K, T, 2] scene frame
    theta = float(graph.theta)
    rot = torch.tensor([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    world = scene_xy.double() @ rot.double() + graph.origin.double()
    prob = torch.softmax(out["pi"][focal], dim=-1)
    return world.numpy(), prob.numpy()
