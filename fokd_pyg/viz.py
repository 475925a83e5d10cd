"""Scene and prediction plots (extra ``viz``: matplotlib).

Everything is drawn in the scene frame of :func:`fokd_pyg.graph.scene_frame` (the
reference agent at the origin heading +x), within ``extent`` metres of the focal agent,
with axes in metres, a scale bar and a legend.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.files import atomic_write
from fokd_pyg.graph import scene_frame
from fokd_pyg.scene import AgentType, Scene

__all__ = [
    "HEATMAP_LABEL",
    "check_plot_output",
    "focal_errors",
    "plot_predictions",
    "plot_scene",
    "save_figure",
]

#: Label (and gid) of the goal heat-map layer of a prediction panel.
HEATMAP_LABEL = "goal heat map"
#: Goals less probable than this fraction of the most probable one are not drawn.
_HEATMAP_FLOOR = 1e-3

_TURN_COLOURS = {0: "#9aa5b1", 1: "#3b7dd8", 2: "#d8833b"}
_FOCAL, _AV, _PROXY = "#d62728", "#1f4fbf", "#e3b505"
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
    cur = scene.historical_steps - 1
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
        obs = scene.valid[a, : scene.historical_steps]
        colour = _agent_colour(scene, a)
        if obs.any():
            ax.plot(*pos[a, : scene.historical_steps][obs].T, "-", color=colour, lw=1.8, zorder=3)
        if scene.valid[a, cur]:
            ax.plot(*pos[a, cur], "o", color=colour, ms=4 if a != scene.focal else 6, zorder=4)
        fut = scene.valid[a, scene.historical_steps :]
        if future and fut.any():
            ax.plot(*pos[a, scene.historical_steps :][fut].T, ":", color=colour, lw=1.4, zorder=3)
        if proxies and obs.sum() > 1 and a != scene.focal:
            steps = np.flatnonzero(obs[1:] & obs[:-1]) + 1
            p0, d = pos[a, steps - 1], pos[a, steps] - pos[a, steps - 1]
            ax.plot(*(p0 + 0.5 * d).T, ".", color=_PROXY, ms=3.5, zorder=3.5)
    ax.set_xlim(centre[0] - extent, centre[0] + extent)
    ax.set_ylim(centre[1] - extent, centre[1] + extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (scene frame)")
    ax.set_ylabel("y [m]")
    ax.tick_params(labelsize=7)
    _scale_bar(ax, centre, extent)


def _agent_colour(scene: Scene, a: int) -> str:
    if a == scene.focal:
        return _FOCAL
    if a == scene.av:
        return _AV
    return _TYPE_COLOURS.get(AgentType(int(scene.agent_type[a])), "#999999")


def _scale_bar(ax: Any, centre: np.ndarray, extent: float) -> None:
    """A 10 m bar (20 m beyond 60 m of extent) in the lower right corner."""
    length = 10.0 if extent <= 60 else 20.0
    x1 = centre[0] + 0.92 * extent
    y = centre[1] - 0.9 * extent
    ax.plot([x1 - length, x1], [y, y], "-", color="black", lw=3, solid_capstyle="butt", zorder=7)
    ax.text(x1 - length / 2, y + 0.03 * extent, f"{length:g} m", ha="center", fontsize=8)


def _draw_heatmap(
    ax: Any, origin: np.ndarray, rot: np.ndarray, goals: np.ndarray, prob: np.ndarray
) -> Any:
    """The goals ``[G, 2]`` (world frame) with probability at least 1e-3 of the largest,
    as small squares on a log colour scale (orange, darker: more probable), under the
    tracks and modes; the scatter's ``PathCollection`` (None without goals)."""
    from matplotlib import colors

    prob = np.asarray(prob, np.float64)
    if prob.size == 0 or float(prob.max()) <= 0.0:
        return None
    top = float(prob.max())
    shown = prob >= top * _HEATMAP_FLOOR
    order = np.argsort(prob[shown])  # most probable drawn last, on top
    local = ((np.asarray(goals, np.float64) - origin) @ rot)[shown][order]
    return ax.scatter(
        local[:, 0], local[:, 1], c=prob[shown][order], s=5, marker="s", linewidths=0,
        cmap="Oranges", norm=colors.LogNorm(top * _HEATMAP_FLOOR, top), alpha=0.9,
        zorder=2, label=HEATMAP_LABEL, gid=HEATMAP_LABEL,
    )  # fmt: skip


def _legend_handles(
    scene: Scene, proxies: bool, predicted: bool, heatmap: bool = False
) -> list[Any]:
    from matplotlib.lines import Line2D

    def line(
        colour: str, label: str, style: str = "-", width: float = 1.6, marker: str = ""
    ) -> Any:
        return Line2D([], [], color=colour, ls=style, lw=width, marker=marker, label=label)

    handles = []
    if scene.has_map:
        handles += [
            line(_TURN_COLOURS[0], "lane: no turn"),
            line(_TURN_COLOURS[1], "lane: left turn"),
            line(_TURN_COLOURS[2], "lane: right turn"),
            line("#9aa5b1", "lane: in intersection", width=2.6),
            line("#9aa5b1", "lane: traffic control", style="--"),
        ]
    handles += [line(_FOCAL, "focal agent", marker="o"), line(_AV, "AV", marker="o")]
    present = {AgentType(int(t)) for t in scene.agent_type}
    handles += [
        line(colour, f"{kind.name.lower()}", marker="o")
        for kind, colour in _TYPE_COLOURS.items()
        if kind in present
    ]
    handles += [line("#555555", "observed"), line("#555555", "future", style=":")]
    if proxies:
        handles.append(
            Line2D([], [], color=_PROXY, ls="", marker=".", label="agent proxies (mapless input)")
        )
    if predicted:
        handles += [line("black", "ground truth", width=2.2), line("#440154", "predicted modes")]
    if heatmap:
        handles.append(
            Line2D([], [], color="#e6550d", ls="", marker="s", label=f"{HEATMAP_LABEL} (goals)")
        )
    return handles


def check_plot_output(out: str | os.PathLike[str]) -> Path:
    """``out`` as a path if an image may be written there; a ``ValueError`` naming it
    when it is a folder. Cheap, so that a command checks it before any work."""
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"plot output {out} is a folder; give a file name such as {out}/plot.png")
    return out


def save_figure(fig: Any, out: str | os.PathLike[str]) -> Path:
    """Save ``fig`` to ``out`` atomically (temp file in the same folder, then rename)."""
    try:
        out = check_plot_output(out)
    except ValueError:
        _pyplot().close(fig)
        raise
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
    observed tracks (solid), futures (dotted), agent proxies (yellow dots), focal (red)
    and AV (blue), with a legend, axes in metres and a scale bar; write an image to
    ``out`` (format from its suffix)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 7))
    _draw_scene(ax, scene, extent, proxies, future=True)
    ax.set_title(f"{scene.scene_id}: {scene.num_agents} agents, {scene.num_lanes} lane segments")
    ax.legend(
        handles=_legend_handles(scene, proxies, predicted=False),
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
    )
    return save_figure(fig, out)


def focal_errors(scene: Scene, traj: np.ndarray) -> tuple[float, float]:
    """minADE and minFDE (metres, minimum-FDE mode) of modes ``traj [K, T_fut, 2]`` (world
    frame) against the focal agent's future, over its observed future steps."""
    truth = scene.positions[scene.focal, scene.historical_steps :].astype(np.float64)
    valid = scene.valid[scene.focal, scene.historical_steps :]
    dist = np.linalg.norm(np.asarray(traj, np.float64) - truth[None], axis=-1)  # [K, T]
    last = int(np.flatnonzero(valid)[-1]) if valid.any() else dist.shape[1] - 1
    best = int(np.argmin(dist[:, last]))
    ade = float(dist[best][valid].mean()) if valid.any() else float("nan")
    return ade, float(dist[best, last])


def plot_predictions(
    scene: Scene,
    predictions: dict[str, tuple[np.ndarray, np.ndarray]],
    out: str | os.PathLike[str],
    extent: float | None = None,
    mapless: dict[str, bool] | None = None,
    heatmaps: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Path:
    """One panel per model: the scene, the focal agent's true future and the model's
    modes, coloured by probability (one colour scale for all panels, the probability
    written at each endpoint); each panel is titled with the model's name and its
    minADE / minFDE on this scene. A goal-based model's panel also shows its goal heat
    map under the modes (``heatmaps``; the layer is labelled :data:`HEATMAP_LABEL`).

    Args:
        scene: The scene (world frame).
        predictions: run name -> (``[K, T_fut, 2]`` focal trajectories in the world
            frame, ``[K]`` mode probabilities).
        out: Image path (format from its suffix).
        extent: Half-width of each panel in metres; None: enough for the focal agent's
            history, future and every mode (at least 20 m).
        mapless: run name -> whether the model is mapless (its panel then shows the agent
            proxies it reads); default: every name other than one starting with "teacher".
        heatmaps: run name -> (``[G, 2]`` the focal agent's scored goals in the world
            frame, ``[G]`` their probabilities), for goal-based models
            (:func:`fokd_pyg.nn.densetnt.heatmap.focal_goal_heatmap`).

    Raises:
        ValueError: when ``heatmaps`` names a run that is not in ``predictions``.
    """
    unknown = sorted(set(heatmaps or {}) - set(predictions))
    if unknown:
        raise ValueError(f"heat maps of {unknown} have no predictions (runs: {list(predictions)})")
    plt = _pyplot()
    from matplotlib import cm, colormaps, colors

    origin, rot = _frame(scene)
    count = len(predictions)
    fig, axes = plt.subplots(1, count, figsize=(5.2 * count + 1.0, 5.6), squeeze=False)
    axes = axes[0]
    norm = colors.Normalize(vmin=0.0, vmax=max(float(np.max(p)) for _, p in predictions.values()))
    cmap = colormaps["viridis_r"]
    truth = (
        scene.positions[scene.focal, scene.historical_steps :].astype(np.float64) - origin
    ) @ rot
    valid = scene.valid[scene.focal, scene.historical_steps :]
    if extent is None:
        focal = (scene.positions[scene.focal].astype(np.float64) - origin) @ rot
        seen = focal[scene.valid[scene.focal]]
        modes = [(np.asarray(t, np.float64) - origin) @ rot for t, _ in predictions.values()]
        points = np.concatenate([seen, *(m.reshape(-1, 2) for m in modes)])
        centre = focal[scene.historical_steps - 1]
        extent = max(20.0, 1.15 * float(np.abs(points - centre).max()))
    any_proxies = False
    for ax, (name, (traj, prob)) in zip(axes, predictions.items()):
        shows_proxies = (mapless or {}).get(name, not name.lower().startswith("teacher"))
        any_proxies |= shows_proxies
        _draw_scene(ax, scene, extent, proxies=shows_proxies, future=False)
        heat = (heatmaps or {}).get(name)
        if heat is not None:
            _draw_heatmap(ax, origin, rot, *heat)
        local = (np.asarray(traj, np.float64) - origin) @ rot
        ax.plot(*truth[valid].T, "-", color="black", lw=2.2, zorder=5)
        ax.plot(*truth[valid][-1], "x", color="black", ms=8, mew=2, zorder=5)
        for k in np.argsort(np.asarray(prob)):  # most probable drawn last, on top
            colour = cmap(norm(float(prob[k])))
            ax.plot(*local[k].T, "-", color=colour, lw=1.8, zorder=6)
            ax.plot(*local[k, -1], "o", color=colour, ms=5, zorder=6)
            ax.annotate(
                f"{float(prob[k]):.2f}", local[k, -1], xytext=(3, 3), textcoords="offset points",
                fontsize=7, color=colour, zorder=7,
            )  # fmt: skip
        ade, fde = focal_errors(scene, traj)
        ax.set_title(f"{name}\nminADE {ade:.2f} m, minFDE {fde:.2f} m", fontsize=10)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=list(axes), label="mode probability",
                 fraction=0.02, pad=0.01)  # fmt: skip
    fig.legend(
        handles=_legend_handles(scene, any_proxies, predicted=True, heatmap=bool(heatmaps)),
        loc="lower center",
        ncol=6,
        fontsize=7,
        bbox_to_anchor=(0.45, -0.08),
    )
    return save_figure(fig, out)
