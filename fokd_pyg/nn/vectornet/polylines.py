"""Vectors and polylines of VectorNet, read from a :class:`~fokd_pyg.graph.SceneGraph`.

VectorNet (Gao et al., CVPR 2020) represents every scene element as a polyline, a set of
vectors. Here, in the scene frame of :mod:`fokd_pyg.graph`:

* an **agent polyline** is one agent's observed track: one vector per observed step
  ``t < T_obs``, from the previous observed position (or the position itself when the
  previous step is unobserved, a zero-length vector) to the position at ``t``. Every
  agent of the graph is observed at least once, so every agent polyline has a vector.
  Vector features ``[start (2), end (2), (t - (T_obs - 1)) / T_obs, one-hot type (6)]``,
  11 values (:data:`AGENT_VECTOR_DIM`).
* a **lane polyline** is a run of consecutive segments of one lane (same scene of the
  batch, same ``lane_id``), cut into chunks of at most ``max_segments`` segments so that
  long lanes do not become one huge, badly localised polyline. Vector features
  ``[start (2), end (2), is_intersection, one-hot turn direction (3), traffic_control]``,
  9 values (:data:`LANE_VECTOR_DIM`).

Each function returns a :class:`Polylines`: vector features, the polyline of every
vector, and the scene of every polyline.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor
from torch_geometric.data import HeteroData

from fokd_pyg.scene import AgentType, TurnDirection

__all__ = [
    "AGENT_VECTOR_DIM",
    "LANE_VECTOR_DIM",
    "Polylines",
    "agent_polylines",
    "lane_chunks",
    "lane_polylines",
    "node_batch",
    "scene_ids",
]

NUM_AGENT_TYPES = len(AgentType)
NUM_TURN_DIRECTIONS = len(TurnDirection)
#: Features of one agent-track vector.
AGENT_VECTOR_DIM = 5 + NUM_AGENT_TYPES
#: Features of one lane-segment vector.
LANE_VECTOR_DIM = 6 + NUM_TURN_DIRECTIONS


@dataclass
class Polylines:
    """Vectors grouped into polylines.

    Attributes:
        features: ``[V, F]`` vector features.
        polyline: ``[V]`` long, polyline index of every vector (in ``[0, P)``).
        batch: ``[P]`` long, scene (graph of the batch) of every polyline.
    """

    features: Tensor
    polyline: Tensor
    batch: Tensor

    @property
    def num_polylines(self) -> int:
        return int(self.batch.numel())


def scene_ids(data: HeteroData) -> str:
    """The ``scene_id`` (s) of a graph or batch, for error messages."""
    ids = getattr(data, "scene_id", None)
    if ids is None:
        return "<unknown>"
    return ", ".join(map(str, ids)) if isinstance(ids, (list, tuple)) else str(ids)


def node_batch(data: HeteroData, node_type: str) -> Tensor:
    """``[M]`` scene index of every ``node_type`` node (zeros for an unbatched graph)."""
    store = data[node_type]
    if "batch" in store:
        return store.batch
    ref = store.position if node_type != "agent" else store.x
    return torch.zeros(store.num_nodes, dtype=torch.long, device=ref.device)


def _one_hot(codes: Tensor, num: int, field: str, data: HeteroData) -> Tensor:
    codes = codes.long()
    if codes.numel() and (int(codes.min()) < 0 or int(codes.max()) >= num):
        raise ValueError(
            f"{field} codes must lie in [0, {num}), got [{int(codes.min())}, "
            f"{int(codes.max())}] (scenes {scene_ids(data)})"
        )
    return F.one_hot(codes, num)


def agent_polylines(data: HeteroData) -> Polylines:
    """One polyline per agent (polyline ``n`` is agent ``n``) from its observed steps.

    Reads ``agent.pos [N, T_obs, 2]``, ``agent.x [N, T_obs, 2]`` (start = ``pos - x``),
    ``agent.padding_mask [N, T]`` and ``agent.type [N]``.
    """
    agent = data["agent"]
    pos, disp = agent.pos, agent.x
    num, t_obs = pos.shape[0], pos.shape[1]
    observed = ~agent.padding_mask[:, :t_obs]  # [N, T_obs]
    owner, step = observed.nonzero(as_tuple=True)  # row-major: grouped by agent, in time
    end = pos[owner, step]
    start = end - disp[owner, step]
    when = (step - (t_obs - 1)).to(pos.dtype).unsqueeze(-1) / t_obs
    kind = _one_hot(agent.type[owner], NUM_AGENT_TYPES, "agent.type", data).to(pos.dtype)
    features = torch.cat([start, end, when, kind], dim=-1)
    if num and int(torch.bincount(owner, minlength=num).min()) == 0:
        raise ValueError(
            f"every agent needs an observed step before T_obs; the batch of scenes "
            f"{scene_ids(data)} has an agent with none"
        )
    return Polylines(features, owner, node_batch(data, "agent"))


def lane_chunks(lane_id: Tensor, batch: Tensor, max_segments: int) -> Tensor:
    """Polyline index ``[L]`` of every lane segment.

    A new polyline starts wherever ``(batch, lane_id)`` changes from the previous
    segment, and after every ``max_segments`` segments of one lane. Segments of one lane
    must be contiguous (as :class:`~fokd_pyg.scene.Scene` requires); a lane id that
    reappears later starts a new polyline.

    Args:
        lane_id: ``[L]`` lane of every segment.
        batch: ``[L]`` scene of every segment (``lane_id`` repeats across scenes).
        max_segments: Largest number of segments of a polyline (>= 1).
    """
    if max_segments < 1:
        raise ValueError(f"max_segments must be >= 1, got {max_segments}")
    num = lane_id.numel()
    if num == 0:
        return torch.zeros(0, dtype=torch.long, device=lane_id.device)
    index = torch.arange(num, device=lane_id.device)
    new_lane = torch.ones(num, dtype=torch.bool, device=lane_id.device)
    new_lane[1:] = (lane_id[1:] != lane_id[:-1]) | (batch[1:] != batch[:-1])
    lane_start = index[new_lane][torch.cumsum(new_lane.long(), 0) - 1]  # [L] first segment
    new_chunk = (index - lane_start) % max_segments == 0
    return torch.cumsum(new_chunk.long(), 0) - 1


def lane_polylines(data: HeteroData, max_segments: int, keep: Tensor | None = None) -> Polylines:
    """Lane polylines (see :func:`lane_chunks`) from the ``lane`` nodes of ``data``.

    Args:
        data: A graph or batch with ``lane`` nodes.
        max_segments: Most segments of one polyline.
        keep: ``[L]`` bool, the lane segments to use (None: all); a lane whose kept
            segments are not contiguous is split where segments were dropped.
    """
    lane = data["lane"]
    batch = node_batch(data, "lane")
    position, vector, lane_id = lane.position, lane.vector, lane.lane_id
    codes = _one_hot(lane.turn_direction, NUM_TURN_DIRECTIONS, "lane.turn_direction", data)
    flags = [lane.is_intersection.unsqueeze(-1), codes, lane.traffic_control.unsqueeze(-1)]
    if keep is not None:
        index = keep.nonzero().view(-1)
        # a dropped segment inside a lane splits it: number the kept runs
        run = torch.cumsum((~keep).long(), 0)  # [L] segments dropped so far
        position, vector, batch = position[index], vector[index], batch[index]
        lane_id = lane_id[index] * (keep.numel() + 1) + run[index]
        flags = [f[index] for f in flags]
    polyline = lane_chunks(lane_id, batch, max_segments)
    dtype = position.dtype
    features = torch.cat([position, position + vector] + [f.to(dtype) for f in flags], dim=-1)
    first = torch.ones_like(polyline, dtype=torch.bool)
    first[1:] = polyline[1:] != polyline[:-1]  # polylines are contiguous runs
    return Polylines(features, polyline, batch[first])
