"""Predictions of a trained model on one scene, back in the world frame."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.frames import from_agent_frame
from fokd_pyg.scene import Scene

__all__ = ["agent_predictions", "focal_prediction", "run_name"]


def run_name(config: Any) -> str:
    """``teacher`` (map input), ``FOKD`` (a distilled student) or ``mapless``."""
    if getattr(config, "distill", None):
        return "FOKD"
    return "teacher" if config.input == "map" else "mapless"


@torch.no_grad()
def agent_predictions(
    model: nn.Module, scene: Scene, config: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every graph agent's modes in the scene's world frame.

    Returns:
        ``world [N, K, T_fut, 2]`` (float64), ``prob [N, K]`` and ``track [N]``, the index
        in ``scene`` of each of the ``N`` agents of the graph (agents the graph leaves out,
        never observed, have no row).
    """
    graph = build_graph(scene, radius=config.radius, proxy_stride=config.proxy_stride)
    model.eval()
    out = model(graph)
    agent = graph["agent"]
    cur = agent.pos.shape[1] - 1
    n, k, t, _ = out["loc"].shape
    loc = from_agent_frame(out["loc"], agent.heading)  # [N, K, T, 2] scene axes
    scene_xy = loc + agent.pos[:, cur].view(n, 1, 1, 2)
    theta = float(graph.theta)
    rot = torch.tensor([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    world = scene_xy.double() @ rot.double() + graph.origin.double()
    prob = torch.softmax(out["pi"], dim=-1)
    return world.numpy(), prob.numpy(), agent.track_index.numpy()


def focal_prediction(model: nn.Module, scene: Scene, config: Any) -> tuple[np.ndarray, np.ndarray]:
    """The focal agent's modes ``[K, T_fut, 2]`` in the scene's world frame and their
    probabilities ``[K]``."""
    world, prob, track = agent_predictions(model, scene, config)
    row = int(np.flatnonzero(track == scene.focal)[0])
    return world[row], prob[row]
