"""The goals of a goal-heat-map teacher in the teacher cache: chosen, named and checked.

The goal side of :mod:`~fokd_pyg.distill.teacher_cache`. A teacher with
``output_distribution = "goal_heatmap"`` (:func:`is_goal_teacher`) adds the per-agent
outputs :data:`GOAL_OUTPUTS` (``goal_frame [N, 3]`` float32, ``target_mask [N]`` bool)
to the cache's fields, and the cache keeps, per batch (:func:`goal_chunk`), the ``top_n``
most probable goals of every agent as chosen by
:func:`~fokd_pyg.distill.goal_heatmap.top_goals`, in its order:

* ``pos [G, 2]`` float32, the goal in the goal frame (teacher output ``goal``);
* ``log_prob [G]`` float32, the teacher's log-probability (``goal_log_prob``, not
  renormalised);
* ``agent [G]`` int32, the agent's row within its scene;
* ``scene [G]`` int32, the dataset index of its scene, non-decreasing.

:func:`with_goals` names them ``goal/<name>`` beside the per-agent fields for the
checksum and the finiteness check; :func:`goal_problem` says why goals read back are
malformed.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from fokd_pyg.distill.cache_integrity import CHUNK, flat_chunks
from fokd_pyg.distill.goal_heatmap import GOAL_HEATMAP, top_goals

__all__ = [
    "GOAL_FIELDS",
    "GOAL_OUTPUTS",
    "goal_chunk",
    "goal_problem",
    "is_goal_teacher",
    "with_goals",
]

#: Per-agent outputs a goal-based teacher adds (stored in float32 / bool).
GOAL_OUTPUTS = ("goal_frame", "target_mask")
#: Cached goal field -> the teacher output it holds (per goal).
GOAL_FIELDS = {"pos": "goal", "log_prob": "goal_log_prob"}


def goal_problem(goals: dict[str, Tensor], num_graphs: int) -> str | None:
    """Why the cached goals are malformed (missing fields, lengths, scene order), or None."""
    wanted = {*GOAL_FIELDS, "agent", "scene"}
    if set(goals) != wanted:
        return f"goal fields {sorted(goals)}, expected {sorted(wanted)}"
    count = goals["scene"].shape[0]
    if any(v.shape[0] != count for v in goals.values()) or goals["pos"].shape[1:] != (2,):
        return "goal fields of different lengths"
    for chunk in flat_chunks(goals["scene"]):
        if chunk.numel() and (int(chunk.min()) < 0 or int(chunk.max()) >= num_graphs):
            return f"goal scene index outside 0..{num_graphs - 1}"
    scene = goals["scene"]
    for start in range(0, count, CHUNK):
        piece = scene[max(start - 1, 0) : start + CHUNK]
        if piece.numel() > 1 and bool((piece[1:] < piece[:-1]).any()):
            return "goals not sorted by scene"
    return None


def with_goals(fields: dict[str, Tensor], goals: dict[str, Tensor] | None) -> dict[str, Tensor]:
    """What the checksum covers: the per-agent fields and the goals (``goal/<name>``)."""
    return {**fields, **{f"goal/{k}": v for k, v in (goals or {}).items()}}


def is_goal_teacher(teacher: nn.Module) -> bool:
    """Whether ``teacher`` outputs a goal heat map (``output_distribution``)."""
    return getattr(teacher, "output_distribution", None) == GOAL_HEATMAP


def goal_chunk(out: dict[str, Tensor], batch: Any, first: int, top_n: int) -> dict[str, Tensor]:
    """The ``top_n`` goals per agent of one batch's output, with their agent's row within
    its scene and the dataset index ``first + b`` of its scene ``b``."""
    missing = [k for k in ("goal", "goal_log_prob", "goal_agent", *GOAL_OUTPUTS) if k not in out]
    if missing:
        raise KeyError(f"the goal-heat-map teacher's output lacks {missing}")
    agent = batch["agent"]
    keep = top_goals(out["goal_log_prob"].detach(), out["goal_agent"], top_n)
    rows = out["goal_agent"][keep]
    scene = agent.batch[rows]
    chunk = {
        name: out[key][keep].detach().to("cpu", torch.float32) for name, key in GOAL_FIELDS.items()
    }
    chunk["agent"] = (rows - agent.ptr[scene]).to("cpu", torch.int32)
    chunk["scene"] = (scene + first).to("cpu", torch.int32)
    return chunk
