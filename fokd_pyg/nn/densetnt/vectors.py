"""DenseTNT's input vectors, in every scene's focal frame, read from a scene graph.

**Focal frame** (:func:`focal_frame`): origin at the focal agent's position at
``T_obs - 1`` and the agent's direction along **+y**, as the official Argoverse
preprocessing (``direction`` option): the direction is the mean of the displacements
over two steps within the last six observed points, ``(p_-1 + p_-2 - p_-5 - p_-6) / 4``,
or the graph's ``heading`` when one of those points is unobserved. A frame is stored as
its origin ``[B, 2]`` and the angle ``[B]`` of its +x axis, both in the scene frame: a
scene-frame point ``p`` has focal-frame coordinates
``rotate_into(p - origin, cos angle, sin angle)``.

**Vectors.** One subgraph encodes agents and lanes, so both become ``D``-wide rows
(zero-padded as the official code does) with disjoint columns:

* agents (:func:`agent_vectors`; polylines of
  :func:`fokd_pyg.nn.vectornet.polylines.agent_polylines`, one vector per observed step):
  columns ``0-3`` start / end, ``4`` time, ``5-10`` one-hot type, ``11`` one (agent),
  ``12`` focal, ``13`` AV;
* lanes (:func:`lane_vectors`; runs of at most ``max_segments`` segments of one lane, as
  :func:`fokd_pyg.nn.vectornet.polylines.lane_polylines` cuts them, so at most
  ``max_segments + 1`` centreline points as an Argoverse lane): the last 11 columns,
  start / end, is-intersection, one-hot turn direction, traffic control, the segment's
  index in its polyline, and one (lane).

Lane segments are kept when their start lies in the ``map_range`` box (Chebyshev
distance in the focal frame) around the focal agent, as the official query of lanes in a
50 m box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor
from torch_geometric.data import HeteroData
from torch_geometric.utils import to_dense_batch

from fokd_pyg.nn.frames import rotate_into
from fokd_pyg.nn.vectornet.polylines import (
    agent_polylines,
    lane_polylines,
    node_batch,
    scene_ids,
)

__all__ = [
    "AGENT_COLUMNS",
    "LANE_COLUMNS",
    "LaneVectors",
    "Vectors",
    "agent_vectors",
    "focal_frame",
    "focal_index",
    "lane_vectors",
    "to_frame",
]

#: Columns used by an agent vector (from the first) and a lane vector (from the last).
AGENT_COLUMNS, LANE_COLUMNS = 14, 11


@dataclass
class Vectors:
    """Vectors grouped into polylines.

    Attributes:
        features: ``[V, D]`` vector rows.
        polyline: ``[V]`` long polyline of every vector (non-decreasing).
        batch: ``[P]`` long scene of every polyline.
    """

    features: Tensor
    polyline: Tensor
    batch: Tensor

    @property
    def num_polylines(self) -> int:
        return int(self.batch.numel())

    def lengths(self) -> Tensor:
        """``[P]`` vectors of every polyline."""
        return torch.bincount(self.polyline, minlength=self.num_polylines)


@dataclass
class LaneVectors(Vectors):
    """Lane vectors and their centreline points.

    Attributes:
        points: ``[P, S + 1, 2]`` centreline points of every lane polyline (focal frame).
        point_mask: ``[P, S + 1]`` bool, real points (a polyline of ``s`` segments has
            ``s + 1``).
    """

    points: Tensor = None  # type: ignore[assignment]
    point_mask: Tensor = None  # type: ignore[assignment]


def focal_index(data: HeteroData) -> Tensor:
    """``[B]`` the focal agent of every scene."""
    agent = data["agent"]
    if "focal_index" not in agent:
        raise ValueError(f"DenseTNT needs agent.focal_index (scenes {scene_ids(data)})")
    return agent.focal_index.view(-1)


def focal_frame(data: HeteroData) -> tuple[Tensor, Tensor]:
    """Origin ``[B, 2]`` and +x angle ``[B]`` of every scene's focal frame (module
    docstring), in scene-frame coordinates."""
    agent = data["agent"]
    focal = focal_index(data)
    pos = agent.pos[focal]  # [B, T_obs, 2]
    t_obs = pos.shape[1]
    heading = agent.heading[focal]
    if t_obs >= 6:
        seen = ~agent.padding_mask[focal, t_obs - 6 : t_obs]
        d = pos[:, -1] + pos[:, -2] - pos[:, -5] - pos[:, -6]
        smooth = torch.atan2(d[:, 1], d[:, 0])
        heading = torch.where(seen.all(-1) & (d.norm(dim=-1) > 0), smooth, heading)
    return pos[:, -1], heading - 0.5 * math.pi


def to_frame(points: Tensor, scene: Tensor, frame: tuple[Tensor, Tensor]) -> Tensor:
    """Scene-frame points ``[M, 2]`` of scenes ``scene [M]`` in those scenes' frames."""
    origin, angle = frame
    return rotate_into(points - origin[scene], torch.cos(angle)[scene], torch.sin(angle)[scene])


def agent_vectors(data: HeteroData, frame: tuple[Tensor, Tensor], dim: int) -> Vectors:
    """Agent polylines (polyline ``n`` is agent ``n``) as ``[V, dim]`` rows."""
    if dim < AGENT_COLUMNS + LANE_COLUMNS:
        raise ValueError(f"dim must be >= {AGENT_COLUMNS + LANE_COLUMNS}, got {dim}")
    agent = data["agent"]
    poly = agent_polylines(data)
    scene = poly.batch[poly.polyline]
    feats = poly.features  # [start, end, when, type one-hot]
    start, end = to_frame(feats[:, 0:2], scene, frame), to_frame(feats[:, 2:4], scene, frame)
    rows = feats.new_zeros(feats.shape[0], dim)
    rows[:, 0:2], rows[:, 2:4], rows[:, 4:11] = start, end, feats[:, 4:11]
    rows[:, 11] = 1.0
    is_focal = torch.zeros(agent.num_nodes, dtype=torch.bool, device=feats.device)
    is_focal[focal_index(data)] = True
    rows[:, 12] = is_focal[poly.polyline].to(rows.dtype)
    if "is_av" in agent:
        rows[:, 13] = agent.is_av[poly.polyline].to(rows.dtype)
    return Vectors(rows, poly.polyline, poly.batch)


def kept_segments(data: HeteroData, frame: tuple[Tensor, Tensor], map_range: float) -> Tensor:
    """``[L]`` bool, the lane segments whose start lies within ``map_range`` (Chebyshev,
    focal frame) of their scene's focal agent."""
    lane = data["lane"]
    local = to_frame(lane.position, node_batch(data, "lane"), frame)
    return local.abs().amax(dim=-1) <= map_range


def lane_vectors(
    data: HeteroData,
    frame: tuple[Tensor, Tensor],
    dim: int,
    max_segments: int = 9,
    map_range: float | None = 50.0,
) -> LaneVectors:
    """Lane polylines as ``[V, dim]`` rows with their centreline points."""
    keep = None if map_range is None else kept_segments(data, frame, map_range)
    poly = lane_polylines(data, max_segments, keep)
    scene = poly.batch[poly.polyline]
    feats = poly.features  # [start, end, is_intersection, turn one-hot, traffic_control]
    start, end = to_frame(feats[:, 0:2], scene, frame), to_frame(feats[:, 2:4], scene, frame)
    num = poly.batch.numel()
    index = torch.arange(feats.shape[0], device=feats.device)
    first = torch.full((num,), feats.shape[0], dtype=torch.long, device=feats.device)
    first = first.scatter_reduce(0, poly.polyline, index, "amin")
    rows = feats.new_zeros(feats.shape[0], dim)
    lane_part = torch.cat(
        [start, end, feats[:, 4:9], (index - first[poly.polyline]).to(feats.dtype)[:, None]], -1
    )
    rows[:, dim - LANE_COLUMNS : dim - 1] = lane_part
    rows[:, dim - 1] = 1.0
    if num == 0:
        points = feats.new_zeros(0, max_segments + 1, 2)
        mask = torch.zeros(0, max_segments + 1, dtype=torch.bool, device=feats.device)
        return LaneVectors(rows, poly.polyline, poly.batch, points, mask)
    starts, real = to_dense_batch(start, poly.polyline, batch_size=num)  # [P, S, 2]
    count = real.sum(-1)  # [P]
    points = torch.cat([starts, starts.new_zeros(num, 1, 2)], 1)
    last = torch.full((num,), -1, dtype=torch.long, device=feats.device)
    last = last.scatter_reduce(0, poly.polyline, index, "amax")
    points[torch.arange(num, device=feats.device), count] = end[last]
    mask = torch.arange(points.shape[1], device=feats.device) <= count.unsqueeze(-1)
    return LaneVectors(rows, poly.polyline, poly.batch, points, mask)
