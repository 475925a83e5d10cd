"""Map-free and map-aware reference predictors on a :class:`~fokd_pyg.scene.Scene`.

* :func:`constant_velocity`: the velocity of the last two observed steps, held.
* :func:`map_oracle`: the "best branch" lane follower. It finds the lane segments the
  agent is on at the current step (within ``max_distance`` of the position and within
  ``max_angle`` of the heading), enumerates the routes forward through the segment
  successor graph far enough for the distance it would cover at its current speed,
  places the future points along each route at that constant speed, and returns the
  route whose endpoint is closest to the true future endpoint. It is an oracle (it
  peeks at the ground truth to choose the branch): an upper bound on what knowing the
  lanes can give a constant-speed predictor, used to show that the map matters.

Both work in the scene's world frame and return ``[T_fut, 2]`` absolute positions.
"""

from __future__ import annotations

import numpy as np

from fokd_pyg.scene import Scene

__all__ = ["constant_velocity", "current_state", "map_oracle"]


def current_state(scene: Scene, agent: int | None = None) -> tuple[int, np.ndarray, np.ndarray]:
    """``(agent, position [2], velocity per step [2])`` at the current step, the velocity
    from the last two observed steps (divided by their step distance).

    Raises:
        SceneError: if the agent is not observed at the current step or has no earlier
            observed step.
    """
    agent = scene.focal if agent is None else int(agent)
    cur = scene.historical_steps - 1
    if not scene.valid[agent, cur]:
        raise scene.error("valid", f"agent {agent} is not observed at the current step {cur}")
    earlier = np.flatnonzero(scene.valid[agent, :cur])
    if earlier.size == 0:
        raise scene.error("valid", f"agent {agent} has only one observed step: no velocity")
    pos = scene.positions[agent, cur].astype(np.float64)
    vel = (pos - scene.positions[agent, earlier[-1]]) / float(cur - earlier[-1])
    return agent, pos, vel


def constant_velocity(scene: Scene, agent: int | None = None) -> np.ndarray:
    """``[T_fut, 2]`` future positions at the last observed velocity (default: focal)."""
    _, pos, vel = current_state(scene, agent)
    steps = np.arange(1, scene.future_steps + 1, dtype=np.float64)[:, None]
    return pos + steps * vel


def _successor_lists(scene: Scene) -> list[np.ndarray]:
    edges = scene.lane_edges.get("successor")
    if scene.num_lanes == 0 or edges is None or edges.shape[1] == 0:
        raise scene.error("lane_edges", "the map oracle needs lane segments with 'successor' edges")
    order = np.argsort(edges[0], kind="stable")
    src, dst = edges[0, order], edges[1, order]
    bounds = np.searchsorted(src, np.arange(scene.num_lanes + 1))
    return [dst[bounds[i] : bounds[i + 1]] for i in range(scene.num_lanes)]


def _start_segments(
    scene: Scene, pos: np.ndarray, heading: np.ndarray, max_distance: float, max_angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """Segments near ``pos`` aligned with ``heading`` and the projection ``t in [0, 1]``."""
    start = scene.lane_start.astype(np.float64)
    vec = scene.lane_vector.astype(np.float64)
    sq = np.einsum("ij,ij->i", vec, vec)
    t = np.clip(np.einsum("ij,ij->i", pos - start, vec) / sq, 0.0, 1.0)
    dist = np.linalg.norm(start + t[:, None] * vec - pos, axis=1)
    cos = vec @ heading / np.sqrt(sq)
    ok = (dist < max_distance) & (cos > np.cos(np.radians(max_angle)))
    if not ok.any():  # off the lanes: take the best aligned segments nearby
        ok = (dist < 2 * max_distance) & (cos > 0.0)
    index = np.flatnonzero(ok)
    index = index[np.argsort(dist[index] - cos[index])][:8]
    return index, t[index]


def _routes(
    successors: list[np.ndarray], first: int, length: float, vec_len: np.ndarray, limit: int
) -> list[list[int]]:
    """Segment sequences from ``first`` covering ``length`` metres (or ending)."""
    done: list[list[int]] = []
    stack = [([first], float(vec_len[first]))]
    while stack and len(done) < limit:
        path, covered = stack.pop()
        nxt = successors[path[-1]]
        if covered >= length or nxt.size == 0:
            done.append(path)
            continue
        if nxt.size == 1:
            stack.append((path + [int(nxt[0])], covered + float(vec_len[nxt[0]])))
            continue
        for b in nxt[::-1]:
            stack.append((path + [int(b)], covered + float(vec_len[b])))
    return done


def map_oracle(
    scene: Scene,
    agent: int | None = None,
    max_distance: float = 2.5,
    max_angle: float = 45.0,
    max_routes: int = 64,
) -> np.ndarray:
    """``[T_fut, 2]``: the best of the lane routes followed at the current speed.

    Args:
        scene: A scene with lane segments and ``lane_edges["successor"]``.
        agent: Agent index (default: the focal agent).
        max_distance: A start segment lies within this distance of the agent (m).
        max_angle: ... and within this angle of its heading (degrees).
        max_routes: At most this many routes are enumerated.

    An agent on no lane (none within twice ``max_distance`` facing its way) gets the
    constant-velocity prediction.

    Raises:
        SceneError: when the scene has no lane segments or no successor edges.
    """
    successors = _successor_lists(scene)
    agent, pos, vel = current_state(scene, agent)
    steps = scene.future_steps
    speed = float(np.linalg.norm(vel))
    cv = pos + np.arange(1, steps + 1)[:, None] * vel
    if speed < 1e-3:
        return cv
    starts, fractions = _start_segments(scene, pos, vel / speed, max_distance, max_angle)
    if starts.size == 0:
        return cv
    target, target_step = _target(scene, agent)
    vec = scene.lane_vector.astype(np.float64)
    vec_len = np.linalg.norm(vec, axis=1)
    lane_start = scene.lane_start.astype(np.float64)
    best, best_err = cv, np.inf
    for seg, frac in zip(starts, fractions, strict=True):
        need = speed * steps + frac * vec_len[seg]
        for path in _routes(successors, int(seg), need, vec_len, max_routes):
            pts = np.concatenate([lane_start[path], (lane_start[path[-1]] + vec[path[-1]])[None]])
            arc = np.concatenate([[0.0], np.cumsum(vec_len[path])])
            s = frac * vec_len[seg] + speed * np.arange(1, steps + 1)
            pred = np.stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])], 1)
            beyond = s > arc[-1]  # a dead end: continue straight along the last segment
            if beyond.any():
                direction = vec[path[-1]] / vec_len[path[-1]]
                pred[beyond] = pts[-1] + (s[beyond] - arc[-1])[:, None] * direction
            err = 0.0 if target is None else float(np.linalg.norm(pred[target_step] - target))
            if err < best_err:
                best, best_err = pred, err
    return best


def _target(scene: Scene, agent: int) -> tuple[np.ndarray | None, int]:
    """The agent's last observed future position and its future step index."""
    fut = np.flatnonzero(scene.valid[agent, scene.historical_steps :])
    if fut.size == 0:
        return None, scene.future_steps - 1
    k = int(fut[-1])
    return scene.positions[agent, scene.historical_steps + k].astype(np.float64), k
