"""Vectorised traffic simulation along routes (numpy, all agents per step at once).

Every moving agent has a :class:`~fokd_pyg.data.synthetic.routes.Route` and an arc
position ``s``. Per step (``dt`` seconds):

* **Car following** (intelligent driver model): the leader of agent ``i`` is the
  nearest agent ``j`` whose current lane appears later on ``i``'s route (same lane
  ahead, or a lane ``i`` is about to enter), found by one ``searchsorted`` of all
  route pieces into the agents sorted by (lane, lane arc); pedestrians neither lead
  nor follow.
* **Curve speeds**: the desired speed is capped by the lane speed limits ahead, as a
  braking envelope ``sqrt(v_lim^2 + 2 b d)`` for a limit ``d`` metres ahead.
* **Controlled junctions** (all-way stop): an agent stops at the stop line (end of
  its approach lane), waits at least ``stop_wait`` seconds, and enters only when no
  other agent holds that junction (was let in and is not yet ``clear_distance``
  metres past its stop line); of several waiting agents the one that has waited
  longest goes first (yielding). Agents go one at a time, so the junction is never
  entered by two at once.

Positions are looked up once at the end from the recorded arc positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fokd_pyg.data.synthetic.routes import Route

__all__ = ["DriverParams", "simulate"]

_COMFORT_DECEL = 2.5
_MAX_DECEL = 8.0
_KEY = 1.0e4  # lane index * _KEY + lane arc: one sortable key per agent position


@dataclass
class DriverParams:
    """Per-agent parameters, arrays ``[N]``: initial arc ``s0``, initial speed ``v0``,
    desired speed cap ``v_desired``, time headway, max acceleration, length,
    ``solid`` (takes part in following: False for pedestrians)."""

    s0: np.ndarray
    v0: np.ndarray
    v_desired: np.ndarray
    headway: np.ndarray
    accel: np.ndarray
    length: np.ndarray
    solid: np.ndarray


def _pad(rows: Sequence[Sequence[float]], fill: float, dtype: type = float) -> np.ndarray:
    width = max(len(r) for r in rows)
    out: np.ndarray = np.full((len(rows), width), fill, dtype)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def simulate(
    routes: list[Route],
    params: DriverParams,
    lane_speed: np.ndarray,
    lane_junction: np.ndarray,
    junction_controlled: np.ndarray,
    steps: int,
    dt: float = 0.1,
    stop_wait: float = 1.0,
    sim_dt: float = 0.3,
    clear_distance: float = 12.0,
) -> np.ndarray:
    """Simulate ``steps`` steps; returns positions ``[N, steps, 2]`` (step 0 = start).

    Args:
        routes: One route per agent.
        params: Driver parameters (``[N]`` arrays).
        lane_speed: ``[K]`` lane speed limits (m/s).
        lane_junction: ``[K]`` junction of a connector lane, -1 for road lanes.
        junction_controlled: ``[J]`` bool, junction is an all-way stop.
        steps: Number of recorded steps.
        dt: Step length in seconds.
        stop_wait: Minimum standstill at a stop line, seconds.
        clear_distance: An agent let into a junction holds it for this many metres.
        sim_dt: Simulation step (a multiple of ``dt``); arc positions are interpolated
            linearly to the recorded steps.
    """
    n = len(routes)
    lengths = np.array([r.length for r in routes])
    base = np.concatenate([[0.0], np.cumsum(lengths + 1000.0)[:-1]])
    g_arc = np.concatenate([r.arc + b for r, b in zip(routes, base, strict=True)])
    g_pts = np.concatenate([r.points for r in routes])

    rl_lane = _pad([r.lanes for r in routes], -2, np.int64)
    rl_start = _pad([r.lane_start for r in routes], np.inf)
    rl_end = _pad([r.lane_end for r in routes], -np.inf)
    rl_off = _pad([r.lane_offset for r in routes], 0.0)
    rl_ok = rl_lane >= 0
    lim = np.where(rl_ok, lane_speed[np.maximum(rl_lane, 0)], 13.0)
    lim = np.where(rl_lane == -2, np.inf, lim)
    # Braking envelope per route point: min over pieces ahead of sqrt(lim^2 + 2 b d).
    owner = np.repeat(np.arange(n), [len(r.arc) for r in routes])
    local = g_arc - base[owner]
    d = rl_start[owner] - local[:, None]
    inside = (d <= 0) & (local[:, None] <= rl_end[owner])
    env = np.where(inside, lim[owner], np.inf)
    ahead = d > 0
    env = np.minimum(
        env,
        np.where(
            ahead, np.sqrt(lim[owner] ** 2 + 2 * _COMFORT_DECEL * np.where(ahead, d, 0)), np.inf
        ),
    )
    g_env = env.min(axis=1)

    # Stop lines: where a route enters a connector of a controlled junction.
    conn_j = np.where(rl_ok, lane_junction[np.maximum(rl_lane, 0)], -1)
    is_stop = (conn_j >= 0) & junction_controlled[np.maximum(conn_j, 0)]
    stop_arc = np.where(is_stop, rl_start, np.inf)
    order = np.argsort(stop_arc, axis=1, kind="stable")
    stop_arc = np.take_along_axis(stop_arc, order, axis=1)
    stop_junc = np.take_along_axis(np.where(is_stop, conn_j, -1), order, axis=1)
    stop_arc = np.concatenate([stop_arc, np.full((n, 1), np.inf)], axis=1)
    stop_junc = np.concatenate([stop_junc, np.full((n, 1), -1)], axis=1)
    num_junctions = max(len(junction_controlled), 1)

    s = params.s0.astype(float).copy()
    v = params.v0.astype(float).copy()
    ptr = (stop_arc < s[:, None] + 0.5).sum(axis=1)  # stops already passed
    any_stops = bool(np.isfinite(stop_arc).any())
    wait = np.zeros(n)
    held = np.full(n, -1)  # junction an agent was released into
    held_arc = np.zeros(n)
    rows = np.arange(n)
    inv_sqrt_ab = 1.0 / (2.0 * np.sqrt(params.accel * _COMFORT_DECEL))
    headway, accel = params.headway, params.accel
    half = params.length / 2.0
    solid = params.solid
    lane_ahead = rl_lane >= 0
    lane_key = np.where(lane_ahead, rl_lane * _KEY, -1.0)
    end_tol = np.where(lane_ahead, rl_end + 1.0, -np.inf)  # pieces off the lane graph: none
    off_q = rl_off - 0.05  # a leader is at least 5 cm ahead
    next_start = np.concatenate([rl_start, np.full((n, 1), np.inf)], axis=1)
    cur_r = np.maximum((rl_start <= s[:, None]).sum(axis=1) - 1, 0)
    # Simulate at sim_dt, record at dt (linear interpolation of the arc positions).
    ratio = max(1, int(round(sim_dt / dt)))
    sim_steps = (steps - 1 + ratio - 1) // ratio + 1
    h = dt * ratio
    accel_h = accel * h
    s_hist = np.empty((sim_steps, n))
    for step in range(sim_steps):
        s_hist[step] = s
        if step == sim_steps - 1:
            break
        moved = next_start[rows, cur_r + 1] <= s
        while moved.any():
            cur_r += moved
            moved = next_start[rows, cur_r + 1] <= s
        cur_lane = rl_lane[rows, cur_r]
        u = s - rl_off[rows, cur_r]
        # Leader: the first agent ahead on each lane of i's route (sorted lane keys).
        key = cur_lane * _KEY + u
        key[~solid | (cur_lane < 0)] = np.inf
        order = np.argsort(key)
        idx = np.searchsorted(key[order], lane_key + np.maximum(s[:, None] - off_q, 0.05))
        jj = order[np.minimum(idx, n - 1)]
        ahead = rl_off + u[jj]
        gaps = ahead - s[:, None]
        found = (idx < n) & (cur_lane[jj] == rl_lane) & (jj != rows[:, None])
        gaps[~found | (ahead > end_tol) | (gaps <= 0.01)] = np.inf
        best = gaps.argmin(axis=1)
        lead = jj[rows, best]
        lead_gap = gaps[rows, best] - half - half[lead]
        lead_v = v[lead]
        gap_eff, v_front = lead_gap, lead_v
        stop_gap = stop_arc[rows, ptr] - s - half if any_stops else None
        if stop_gap is not None and (stop_gap < lead_gap).any():
            next_j = stop_junc[rows, ptr]
            at_line = (stop_gap < 4.5) & (v < 0.3)
            wait = np.where(at_line, wait + h, 0.0)
            # An agent holds a junction from its release until it is clear_distance in.
            held[s > held_arc + clear_distance] = -1
            inside = np.bincount(held[held >= 0], minlength=num_junctions)
            others = inside[np.maximum(next_j, 0)] - (held == next_j)
            ready = at_line & (wait >= stop_wait) & (others == 0)
            overshot = stop_gap < -0.5  # started too close to brake: through the line
            if ready.any() or overshot.any():
                cand = np.flatnonzero(ready)
                cand = cand[np.lexsort((cand, -wait[cand]))]
                _, first = np.unique(next_j[cand], return_index=True)
                go = np.union1d(cand[first], np.flatnonzero(overshot))
                held[go] = next_j[go]
                held_arc[go] = stop_arc[go, ptr[go]]
                ptr[go] += 1
                wait[go] = 0.0
                stop_gap = stop_arc[rows, ptr] - s - half
            use_stop = stop_gap < lead_gap
            gap_eff = np.where(use_stop, stop_gap, lead_gap)
            v_front = np.where(use_stop, 0.0, lead_v)
        v_free = np.maximum(np.minimum(params.v_desired, np.interp(base + s, g_arc, g_env)), 0.1)
        s_star = 2.0 + np.maximum(0.0, v * (headway + (v - v_front) * inv_sqrt_ab))
        ratio_v = np.square(v / v_free)
        dv = accel_h * (1.0 - ratio_v * ratio_v - np.square(s_star / np.maximum(gap_eff, 0.2)))
        v_new = np.maximum(v + np.clip(dv, -_MAX_DECEL * h, accel_h), 0.0)
        s = np.minimum(s + 0.5 * h * (v + v_new), lengths)
        v = v_new
    k = np.arange(steps)
    lo, frac = k // ratio, (k % ratio / ratio)[:, None]
    hi = np.minimum(lo + 1, sim_steps - 1)
    s_rec = s_hist[lo] * (1.0 - frac) + s_hist[hi] * frac
    where = base[None, :] + np.minimum(s_rec, lengths[None, :])
    x = np.interp(where, g_arc, g_pts[:, 0])
    y = np.interp(where, g_arc, g_pts[:, 1])
    return np.stack([x.T, y.T], axis=-1)
