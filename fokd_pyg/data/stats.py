"""Scene statistics for ``fokd data stats``: does the map matter, can proxies carry it?

Per source (all scenes or the first ``limit``):

* ``agents`` / ``lane_segments``: per scene, mean and median; ``partial_share``: share
  of agents not observed at every step.
* ``turning_share``: share of focal futures that turn or curve. Headings are chords
  over ``0.5 s`` (5 steps); a future *turns* when some future chord of at least 1 m
  deviates more than 30 degrees from the chord ending at the current step.
* ``cv_*``: constant velocity (last two observed steps) on the focal agent, K = 1:
  ``minADE_1`` (mean L2 over valid future steps), ``minFDE_1`` (L2 at the last valid
  future step), ``MR_1`` (share with FDE > 2 m). Computed for every source.
* ``oracle_*``: the same metrics for :func:`~fokd_pyg.data.baselines.map_oracle`, and
  ``oracle_cv_fde_ratio`` = mean oracle FDE / mean CV FDE over the same scenes; None
  when no scene has a lane graph (successor edges between different lanes, see
  :func:`has_lane_graph`).
* ``proxy_coverage``: mean over scenes of the share of the focal agent's valid future
  positions that lie within 2 m of an observed displacement of *another* agent (both
  endpoints observed at or before the current step, at least 0.2 m long) pointing
  within 30 degrees of the focal agent's direction there (a 0.4 s chord; a nearly
  stationary focal point, chord < 0.5 m, needs only the distance). This needs no map,
  so it is computed for every source.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fokd_pyg.data.baselines import constant_velocity, map_oracle
from fokd_pyg.data.source import SceneSource
from fokd_pyg.scene import Scene

__all__ = [
    "STAT_HELP",
    "format_stats",
    "has_lane_graph",
    "plural",
    "proxy_coverage",
    "scene_stats",
    "trajectory_errors",
    "turning_mask",
    "turns",
]

_TURN_DEG = 30.0
_CHORD = 5

#: One line per row of :func:`scene_stats` (the third column of :func:`format_stats`).
STAT_HELP: dict[str, str] = {
    "source": "data source",
    "scenes": "scenes measured",
    "agents_mean": "agents per scene, mean",
    "agents_median": "agents per scene, median",
    "lane_segments_mean": "lane segments per scene, mean",
    "lane_segments_median": "lane segments per scene, median",
    "partial_share": "share of agents not observed at every step",
    "turning_share": "share of focal futures that turn or curve (> 30 deg)",
    "cv_minADE_1": "constant velocity, focal agent: mean L2 over the future (m)",
    "cv_minFDE_1": "constant velocity: L2 at the last future step (m)",
    "cv_MR_1": "constant velocity: share with final error > 2 m",
    "oracle_minADE_1": "map oracle (best lane route at current speed): ADE (m)",
    "oracle_minFDE_1": "map oracle: final error (m); lower than cv = the map helps",
    "oracle_MR_1": "map oracle: share with final error > 2 m",
    "oracle_cv_fde_ratio": "oracle FDE / cv FDE on scenes with a lane graph",
    "proxy_coverage": "share of the focal future within 2 m of others' observed tracks",
}


def trajectory_errors(
    pred: np.ndarray, scene: Scene, agent: int | None = None
) -> tuple[float, float]:
    """``(ADE, FDE)`` of ``pred [T_fut, 2]`` against the agent's valid future steps."""
    agent = scene.focal if agent is None else agent
    ok = scene.valid[agent, scene.historical_steps :]
    if not ok.any():
        return float("nan"), float("nan")
    err = np.linalg.norm(pred - scene.positions[agent, scene.historical_steps :], axis=1)
    return float(err[ok].mean()), float(err[np.flatnonzero(ok)[-1]])


def turning_mask(positions: np.ndarray, valid: np.ndarray, historical_steps: int) -> np.ndarray:
    """``[N]`` bool: whose future turns or curves, for tracks ``[N, T, 2]`` with
    ``valid [N, T]`` (see the module docstring for the definition)."""
    pos = positions.astype(np.float64)
    cur = historical_steps - 1
    n, t = valid.shape
    if cur < _CHORD or t <= historical_steps:
        return np.zeros(n, bool)
    now = pos[:, cur] - pos[:, cur - _CHORD]
    now_ok = valid[:, cur] & valid[:, cur - _CHORD] & ((now**2).sum(-1) >= 1.0)
    ends = np.arange(cur + _CHORD, t)
    if ends.size == 0:
        return np.zeros(n, bool)
    chords = pos[:, ends] - pos[:, ends - _CHORD]
    ok = valid[:, ends] & valid[:, ends - _CHORD] & ((chords**2).sum(-1) >= 1.0)
    dev = np.arctan2(chords[..., 1], chords[..., 0]) - np.arctan2(now[:, 1], now[:, 0])[:, None]
    dev = np.abs((dev + np.pi) % (2 * np.pi) - np.pi)
    return now_ok & (ok & (dev > np.radians(_TURN_DEG))).any(axis=1)


def turns(scene: Scene, agent: int | None = None) -> bool:
    """Whether the agent's future turns or curves (see the module docstring)."""
    agent = scene.focal if agent is None else agent
    sl = slice(agent, agent + 1)
    return bool(turning_mask(scene.positions[sl], scene.valid[sl], scene.historical_steps)[0])


def proxy_coverage(scene: Scene, radius: float = 2.0, max_angle: float = 30.0) -> float:
    """Share of the focal's valid future positions covered by other agents' observed
    displacements (see the module docstring); NaN without a valid future."""
    f, t_obs = scene.focal, scene.historical_steps
    fut = np.flatnonzero(scene.valid[f, t_obs:]) + t_obs
    if fut.size == 0:
        return float("nan")
    pos = scene.positions.astype(np.float64)
    hist = scene.valid[:, :t_obs]
    both = hist[:, 1:] & hist[:, :-1]
    both[f] = False
    a, k = np.nonzero(both)
    start, vec = pos[a, k], pos[a, k + 1] - pos[a, k]
    long = np.linalg.norm(vec, axis=1) >= 0.2
    start, vec = start[long], vec[long]
    if start.shape[0] == 0:
        return 0.0
    pts = pos[f, fut]
    lo = np.clip(fut - 2, 0, scene.num_steps - 1)
    hi = np.clip(fut + 2, 0, scene.num_steps - 1)
    chord = pos[f, hi] - pos[f, lo]
    d = pts[:, None, :] - start[None]
    sq = np.einsum("ij,ij->i", vec, vec)
    t = np.clip(np.einsum("pmi,mi->pm", d, vec) / sq, 0.0, 1.0)
    dist = np.linalg.norm(d - t[..., None] * vec[None], axis=-1)
    chord_len = np.linalg.norm(chord, axis=1)
    cos = (chord @ vec.T) / np.maximum(chord_len[:, None] * np.sqrt(sq)[None], 1e-9)
    aligned = (cos > np.cos(np.radians(max_angle))) | (chord_len < 0.5)[:, None]
    return float(((dist < radius) & aligned).any(axis=1).mean())


def has_lane_graph(scene: Scene) -> bool:
    """Whether the scene's successor edges join different lanes (within-lane chains
    alone, as Argoverse 1 mini has, are no lane graph: nothing says where lanes go)."""
    edges = scene.lane_edges.get("successor")
    if scene.num_lanes == 0 or edges is None or edges.shape[1] == 0:
        return False
    return bool((scene.lane_id[edges[0]] != scene.lane_id[edges[1]]).any())


def scene_stats(
    source: SceneSource, limit: int | None = None, progress: bool = True
) -> dict[str, Any]:
    """Statistics of ``source`` (see the module docstring for every entry)."""
    count = len(source) if limit is None else min(int(limit), len(source))
    indices: Any = range(count)
    if progress:
        from tqdm import tqdm

        indices = tqdm(
            indices, desc=f"stats {getattr(source, 'name', 'source')}", unit="scene", leave=False
        )
    agents, lanes, partial, turning, coverage = [], [], [], [], []
    cv, oracle = [], []
    for i in indices:
        scene = source[i]
        agents.append(scene.num_agents)
        lanes.append(scene.num_lanes)
        partial.append(float((~scene.valid.all(axis=1)).mean()))
        turning.append(turns(scene))
        coverage.append(proxy_coverage(scene))
        cv_err = trajectory_errors(constant_velocity(scene), scene)
        cv.append(cv_err)
        if has_lane_graph(scene):
            oracle.append((cv_err, trajectory_errors(map_oracle(scene), scene)))
    out: dict[str, Any] = {
        "source": getattr(source, "name", type(source).__name__),
        "scenes": count,
    }
    out["agents_mean"], out["agents_median"] = _mean(agents), _median(agents)
    out["lane_segments_mean"], out["lane_segments_median"] = _mean(lanes), _median(lanes)
    out["partial_share"] = _mean(partial)
    out["turning_share"] = _mean(turning)
    out.update(_metrics("cv", cv))
    if oracle:
        out.update(_metrics("oracle", [o for _, o in oracle]))
        cv_fde = np.nanmean([c[1] for c, _ in oracle])
        out["oracle_cv_fde_ratio"] = float(out["oracle_minFDE_1"] / cv_fde) if cv_fde > 0 else None
    else:
        out.update({f"oracle_{k}": None for k in ("minADE_1", "minFDE_1", "MR_1")})
        out["oracle_cv_fde_ratio"] = None
    out["proxy_coverage"] = _mean(coverage)
    return out


def _mean(values: list[Any]) -> float | None:
    arr = np.asarray(values, np.float64)
    arr = arr[~np.isnan(arr)]
    return float(arr.mean()) if arr.size else None


def _median(values: list[Any]) -> float | None:
    return float(np.median(values)) if values else None


def _metrics(prefix: str, errors: list[tuple[float, float]]) -> dict[str, float | None]:
    arr = np.asarray(errors, np.float64).reshape(-1, 2)
    arr = arr[~np.isnan(arr).any(axis=1)]
    if arr.size == 0:
        return {f"{prefix}_minADE_1": None, f"{prefix}_minFDE_1": None, f"{prefix}_MR_1": None}
    return {
        f"{prefix}_minADE_1": float(arr[:, 0].mean()),
        f"{prefix}_minFDE_1": float(arr[:, 1].mean()),
        f"{prefix}_MR_1": float((arr[:, 1] > 2.0).mean()),
    }


def plural(count: int, noun: str) -> str:
    """``"1 scene"``, ``"2 scenes"``: a count with its noun in the right number."""
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def format_stats(stats: dict[str, Any], explain: bool = True) -> str:
    """An aligned table of ``stats``: name, value (None printed as ``-``) and, with
    ``explain``, what the row measures (:data:`STAT_HELP`; see the module docstring)."""
    width = max(len(k) for k in stats)
    lines = []
    for key, value in stats.items():
        if value is None:
            text = "-"
        elif isinstance(value, float):
            text = f"{value:.3f}" if abs(value) < 1000 else f"{value:.1f}"
        else:
            text = str(value)
        line = f"{key:<{width}}  {text:>10}"
        if explain and key in STAT_HELP:
            line += f"  {STAT_HELP[key]}"
        lines.append(line)
    return "\n".join(lines)
