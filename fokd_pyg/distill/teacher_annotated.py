"""The reading side of the teacher cache (:mod:`fokd_pyg.distill.teacher_cache`).

:class:`TeacherAnnotated` wraps the dataset and attaches the cached rows to each graph's
``agent`` store (``teacher_<name>``) and its goals to a ``teacher_goal`` node store; PyG's
collation then concatenates them in the batch's order, and
:func:`teacher_outputs_from_batch` turns a batch back into the ``{"taps": ..., "out":
...}`` the :class:`~fokd_pyg.distill.Distiller` accepts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch_geometric.data import HeteroData

from fokd_pyg.distill.teacher_outputs import TeacherOutputs
from fokd_pyg.nn.taps import TapRecord

if TYPE_CHECKING:
    from fokd_pyg.distill.teacher_cache import TeacherCache

__all__ = ["GOAL_STORE", "OUTPUTS", "PREFIX", "TeacherAnnotated", "teacher_outputs_from_batch"]

#: Prefix of the agent fields that carry the cached rows.
PREFIX = "teacher_"
#: Node store of an annotated graph that holds its cached goals.
GOAL_STORE = "teacher_goal"
#: The teacher outputs every cache holds per agent.
OUTPUTS = ("loc", "scale", "pi")


class TeacherAnnotated(torch.utils.data.Dataset):
    """``dataset[i]`` with the cached teacher rows attached as ``agent['teacher_<field>']``
    (fresh tensors) and, for a goal-based teacher, its goals as the node store
    ``teacher_goal`` (``pos [G_i, 2]``, ``log_prob [G_i]``, ``agent_row [G_i]``: the
    agent's row within the graph)."""

    def __init__(self, dataset: Any, cache: TeacherCache) -> None:
        if len(cache) != len(dataset):
            raise ValueError(f"teacher cache has {len(cache)} graphs, dataset {len(dataset)}")
        self.dataset, self.cache = dataset, cache

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        graph = self.dataset[index]
        agent = graph["agent"]
        rows = self.cache.rows(index)
        if next(iter(rows.values())).shape[0] != agent.num_nodes:
            raise ValueError(
                f"teacher cache rows of graph {index} ({graph.scene_id}) do not match its agents"
            )
        for name, value in rows.items():
            agent[PREFIX + name.replace("/", "_")] = value.clone()
        goals = self.cache.goal_rows(index)
        if goals is not None:
            row = goals["agent"].long()
            if row.numel() and int(row.max()) >= agent.num_nodes:
                raise ValueError(
                    f"teacher cache goals of graph {index} ({graph.scene_id}) name agent "
                    f"{int(row.max())} of {agent.num_nodes}"
                )
            store = graph[GOAL_STORE]
            store.num_nodes = int(row.numel())
            store.pos, store.log_prob = goals["pos"].clone(), goals["log_prob"].clone()
            store.agent_row = row
        return graph


def teacher_outputs_from_batch(batch: HeteroData, taps: Sequence[str]) -> TeacherOutputs:
    """The Distiller's ``teacher_outputs`` from a batch of :class:`TeacherAnnotated` graphs
    (float32 again). A batch with cached goals adds the goal-heat-map outputs: ``goal [G,
    2]``, ``goal_log_prob [G]``, ``goal_agent [G]`` (row in the batch), ``goal_batch
    [G]``, ``goal_frame [N, 3]`` and ``target_mask [N]``."""
    agent = batch["agent"]
    records = {
        name: TapRecord(agent[f"{PREFIX}tap_{name}"].float(), agent[f"{PREFIX}mask_{name}"])
        for name in taps
    }
    out = {name: agent[f"{PREFIX}out_{name}"].float() for name in OUTPUTS}
    if GOAL_STORE in batch.node_types:
        goals = batch[GOAL_STORE]
        count = goals.pos.shape[0]
        scene = goals.batch if "batch" in goals else goals.agent_row.new_zeros(count)
        offset = agent.ptr[scene] if "ptr" in agent else torch.zeros_like(scene)
        out.update(
            goal=goals.pos.float(),
            goal_log_prob=goals.log_prob.float(),
            goal_agent=goals.agent_row + offset,
            goal_batch=scene,
            goal_frame=agent[f"{PREFIX}out_goal_frame"].float(),
            target_mask=agent[f"{PREFIX}out_target_mask"].bool(),
        )
    return {"taps": records, "out": out}
