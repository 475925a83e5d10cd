"""A goal-based model's goal heat map of one scene's focal agent, in the world frame."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.frames import from_agent_frame
from fokd_pyg.scene import Scene

__all__ = ["focal_goal_heatmap"]


@torch.no_grad()
def focal_goal_heatmap(
    model: nn.Module, scene: Scene, config: Any
) -> tuple[np.ndarray, np.ndarray]:
    """The scored goals of ``scene``'s focal agent and their probabilities.

    A goal ``g`` of agent ``i`` lies in its goal frame (``goal_frame[i] = (x, y,
    theta)`` in the agent's frame, see :mod:`fokd_pyg.distill.goal_heatmap`): its agent-frame
    position is ``(x, y) + R(theta) g``, rotated and shifted into the scene frame by the
    agent's heading and position, then into the world frame as
    :func:`fokd_pyg.predict.agent_predictions` does for the modes.

    Args:
        model: A goal-based model (``output_distribution = "goal_heatmap"``: outputs
            ``goal [G, 2]``, ``goal_log_prob [G]``, ``goal_agent [G]``, ``goal_frame [N,
            3]``), e.g. :class:`~fokd_pyg.nn.densetnt.DenseTNT`.
        scene: The scene.
        config: Its training config (``radius``, ``proxy_stride`` of the graph).

    Returns:
        ``goals [G_f, 2]`` (world frame, float64) and ``prob [G_f]`` (summing to one; both
        empty when the focal agent has no goals, e.g. no lanes in range).

    Raises:
        ValueError: naming the model, when it outputs no goal heat map.
    """
    graph = build_graph(scene, radius=config.radius, proxy_stride=config.proxy_stride)
    model.eval()
    out = model(graph)
    missing = [k for k in ("goal", "goal_log_prob", "goal_agent", "goal_frame") if k not in out]
    if missing:
        raise ValueError(
            f"{type(model).__name__} draws no goal heat map: its output lacks {missing}"
        )
    agent = graph["agent"]
    row = int(torch.nonzero(agent.track_index == scene.focal)[0])
    mine = out["goal_agent"] == row
    goals, log_prob = out["goal"][mine].double(), out["goal_log_prob"][mine].double()
    x, y, theta = out["goal_frame"][row].double().unbind()
    c, s = torch.cos(theta), torch.sin(theta)
    local = torch.stack(
        (x + goals[:, 0] * c - goals[:, 1] * s, y + goals[:, 0] * s + goals[:, 1] * c), -1
    )
    cur = agent.pos.shape[1] - 1
    scene_xy = from_agent_frame(local[None], agent.heading[row : row + 1].double())[0]
    scene_xy = scene_xy + agent.pos[row, cur].double()
    angle = float(graph.theta)
    rot = torch.tensor([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
    world = scene_xy @ rot.double() + graph.origin.double()
    prob = torch.softmax(log_prob, 0) if log_prob.numel() else log_prob
    return world.numpy(), prob.numpy()
