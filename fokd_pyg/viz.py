"""Scene and prediction plots (extra ``viz``: matplotlib).

Everything is drawn in the scene frame of :func:`fokd_pyg.graph.scene_frame` (the
reference agent at the origin heading +x), within ``extent`` metres of the focal agent.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.files import atomic_write
from fokd_pyg.graph import scene_frame
from fokd_pyg.scene import AgentType, Scene

__all__ = ["plot_predictions", "plot_scene", "save_figure"]

_TURN_COLOURS = {0: "#9aa5b1", 1: "#3b7dd8", 2: "#d8833b"}
_TYPE_COLOURS = {
    AgentType.VEHICLE: "#2f6f4f",
    AgentType.PEDESTRIAN: "#a83279",
    AgentType.CYCLIST: "#7a5cc7",
    AgentType.BUS: "#2f5f6f",
    AgentType.STATIC: "#777777",
    AgentType.UNKNOWN: "#999999",
}


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("plots need matplotlib: pip install 'fokd-pyg[viz]'") from exc
    return plt


def _frame(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    origin, theta = scene_frame(scene)
    c, s = np.cos(theta), np.sin(theta)
    return origin, np.array([[c, -s], [s, c]])  # p_scene = (p - origin) @ rot


def _draw_scene(ax: Any, scene: Scene, extent: float, proxies: bool, future: bool) -> None:
    origin, rot = _frame(scene)
    cur = scene.num_obs - 1
    pos = (scene.positions.astype(np.float64) - origin) @ rot
    centre = pos[scene.focal, cur]
    if scene.has_map:
        start = (scene.lane_start.astype(np.float64) - origin) @ rot
        end = start + scene.lane_vector.astype(np.float64) @ rot
        for i in range(scene.num_lanes):
            colour = _TURN_COLOURS.get(int(scene.turn_direction[i]), "#9aa5b1")
            width = 1.6 if scene.is_intersection[i] else 0.8
            style = "--" if scene.traffic_control[i] else "-"
            ax.plot(*np.stack([start[i], end[i]]).T, style, color=colour, lw=width, zorder=1)
    for a in range(scene.num_agents):
        obs = scene.valid[a, : scene.num_obs]
        colour = _TYPE_COLOURS.get(AgentType(int(scene.agent_type[a])), "#999999")
        if a == scene.focal:
            colour = "#d62728"
        elif a == scene.av:
            colour = "#1f4fbf"
        if obs.any():
            ax.plot(*pos[a, : scene.num_obs][obs].T, "-", color=colour, lw=1.8, zorder=3)
        if scene.valid[a, cur]:
            ax.plot(*pos[a, cur], "o", color=colour, ms=4 if a != scene.focal else 6, zorder=4)
        fut = scene.valid[a, scene.num_obs :]
        if future and fut.any():
            ax.plot(*pos[a, scene.num_obs :][fut].T, ":", color=colour, lw=1.4, zorder=3)
        if proxies and obs.sum() > 1 and a != scene.focal:
            steps = np.flatnonzero(obs[1:] & obs[:-1]) + 1
            p0, d = pos[a, steps - 1], pos[a, steps] - pos[a, steps - 1]
            ax.quiver(*p0.T, *d.T, angles="xy", scale_units="xy", scale=1, color="#e3b505",
                      width=0.003, zorder=2)  # fmt: skip
    ax.set_xlim(centre[0] - extent, centre[0] + extent)
    ax.set_ylim(centre[1] - extent, centre[1] + extent)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def save_figure(fig: Any, out: str | os.PathLike[str]) -> Path:
    """Save ``fig`` to ``out`` atomically (temp file in the same folder, then rename)."""
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"plot output {out} is a folder; give a file name such as {out}/plot.png")
    kind = out.suffix.lstrip(".").lower() or "png"
    try:
        with atomic_write(out) as f:
            fig.savefig(f, format=kind, dpi=130, bbox_inches="tight")
    finally:
        _pyplot().close(fig)
    return out


def plot_scene(
    scene: Scene, out: str | os.PathLike[str], extent: float = 60.0, proxies: bool = True
) -> Path:
    """Draw lanes (colour: turn direction, width: intersection, dashed: traffic control),
    observed tracks (solid), futures (dotted), agent proxies (yellow arrows), focal (red)
    and AV (blue); write a PNG to ``out``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_scene(ax, scene, extent, proxies, future=True)
    ax.set_title(f"{scene.scene_id}: {scene.num_agents} agents, {scene.num_lanes} lane segments")
    return save_figure(fig, out)


def plot_predictions(
    scene: Scene,
    predictions: dict[str, tuple[np.ndarray, np.ndarray]],
    out: str | os.PathLike[str],
    extent: float = 50.0,
) -> Path:
    """One panel per model: the scene without proxies, the focal's true future and the
    model's modes.

    Args:
        scene: The scene (world frame).
        predictions: model name -> (``[K, T_fut, 2]`` focal trajectories in the world
            frame, ``[K]`` mode probabilities).
        out: PNG path.
    """
    plt = _pyplot()
    origin, rot = _frame(scene)
    fig, axes = plt.subplots(1, len(predictions), figsize=(5.5 * len(predictions), 5.5))
    axes = np.atleast_1d(axes)
    for ax, (name, (traj, prob)) in zip(axes, predictions.items()):
        _draw_scene(ax, scene, extent, proxies=name.lower() != "teacher", future=False)
        local = (np.asarray(traj, np.float64) - origin) @ rot
        truth = (scene.positions[scene.focal, scene.num_obs :].astype(np.float64) - origin) @ rot
        ax.plot(*truth.T, "-", color="black", lw=2.2, zorder=5, label="ground truth")
        for k in np.argsort(-np.asarray(prob)):
            alpha = 0.35 + 0.65 * float(prob[k]) / float(np.max(prob))
            ax.plot(*local[k].T, "-", color="#17becf", lw=1.6, alpha=alpha, zorder=6)
            ax.plot(*local[k, -1], "*", color="#17becf", ms=8, alpha=alpha, zorder=6)
        ax.set_title(name)
    axes[0].legend(loc="lower left", fontsize=8)
    return save_figure(fig, out)
