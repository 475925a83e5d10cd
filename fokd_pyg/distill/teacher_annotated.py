"""The reading side of the teacher cache (:mod:`fokd_pyg.distill.teacher_cache`).

:class:`TeacherAnnotated` wraps the dataset and marks each graph with its cache index
(``teacher_index``) and, for a goal-based teacher, attaches its goals as a
``teacher_goal`` node store; :func:`teacher_outputs_from_batch` then gathers the rows of
a batch's graphs from the cache, one indexing per field, and returns the ``{"taps":
..., "out": ...}`` the :class:`~fokd_pyg.distill.Distiller` accepts. Gathering per batch
spares PyG's collation a dozen row fields per graph, most of what reading the cache
added to a training step.

With ``attach_rows=True`` the rows are attached to each graph's ``agent`` store
(``teacher_<name>``) instead and collation concatenates them: the same values, for code
that reads the graphs themselves.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor
from torch_geometric.data import HeteroData

from fokd_pyg.distill.teacher_outputs import TeacherOutputs
from fokd_pyg.nn.taps import TapRecord

if TYPE_CHECKING:
    from fokd_pyg.distill.teacher_cache import TeacherCache

__all__ = [
    "GOAL_STORE",
    "INDEX",
    "OUTPUTS",
    "PREFIX",
    "TeacherAnnotated",
    "batch_cache_rows",
    "teacher_outputs_from_batch",
]

#: Prefix of the agent fields that carry the cached rows.
PREFIX = "teacher_"
#: Node store of an annotated graph that holds its cached goals.
GOAL_STORE = "teacher_goal"
#: Graph attribute holding the graph's index in the cache (``[B]`` in a batch).
INDEX = "teacher_index"
#: The teacher outputs every cache holds per agent.
OUTPUTS = ("loc", "scale", "pi")


class TeacherAnnotated(torch.utils.data.Dataset):
    """``dataset[i]`` with its cache index ``i`` as the graph attribute ``teacher_index``
    and, for a goal-based teacher, its goals as the node store ``teacher_goal`` (``pos
    [G_i, 2]``, ``log_prob [G_i]``, ``agent_row [G_i]``: the agent's row within the
    graph).

    Args:
        dataset: The graphs, indexed as when the cache was built.
        cache: Their teacher cache.
        attach_rows: Also attach the cached per-agent rows as ``agent['teacher_<field>']``
            (fresh tensors); False leaves them in the cache for
            :func:`teacher_outputs_from_batch` to gather per batch.
    """

    def __init__(self, dataset: Any, cache: TeacherCache, attach_rows: bool = True) -> None:
        if len(cache) != len(dataset):
            raise ValueError(f"teacher cache has {len(cache)} graphs, dataset {len(dataset)}")
        self.dataset, self.cache, self.attach_rows = dataset, cache, attach_rows

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        graph = self.dataset[index]
        agent = graph["agent"]
        graph[INDEX] = index
        if self.attach_rows:
            rows = self.cache.rows(index)
            if next(iter(rows.values())).shape[0] != agent.num_nodes:
                raise ValueError(
                    f"teacher cache rows of graph {index} ({graph.scene_id}) do not match "
                    "its agents"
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


def batch_cache_rows(batch: HeteroData, cache: TeacherCache) -> dict[str, Tensor]:
    """The cached per-agent rows of a batch's graphs, ``{field: [N, ...]}`` in the batch's
    agent order, gathered from ``cache`` by the graphs' ``teacher_index`` (one
    ``index_select`` per field).

    Raises:
        ValueError: a graph whose cached rows do not match its agents, named with its
            scene.
    """
    index = torch.as_tensor(batch[INDEX]).view(-1).long()
    agent = batch["agent"]
    ptr = cache.ptr.long()
    counts = ptr[index + 1] - ptr[index]
    agents = agent.ptr.diff() if "ptr" in agent else torch.tensor([agent.num_nodes])
    wrong = torch.nonzero(counts != agents).flatten()
    if wrong.numel():
        k = int(wrong[0])
        scene = batch.scene_id[k] if isinstance(batch.scene_id, list) else batch.scene_id
        raise ValueError(
            f"teacher cache rows of graph {int(index[k])} ({scene}) do not match its agents "
            f"({int(counts[k])} rows, {int(agents[k])} agents)"
        )
    # row r of the batch is row (ptr[graph] + r - first row of that graph) of the cache
    first = torch.cumsum(counts, 0) - counts
    rows = torch.repeat_interleave(ptr[index] - first, counts) + torch.arange(int(counts.sum()))
    return {name: value.index_select(0, rows) for name, value in cache.fields.items()}


def teacher_outputs_from_batch(
    batch: HeteroData, taps: Sequence[str], cache: TeacherCache | None = None
) -> TeacherOutputs:
    """The Distiller's ``teacher_outputs`` from a batch of :class:`TeacherAnnotated` graphs
    (float32 again): the rows gathered from ``cache`` (:func:`batch_cache_rows`), or
    read from the agent fields the graphs carry (``attach_rows=True``) when ``cache`` is
    None. A batch with cached goals adds the goal-heat-map outputs: ``goal [G, 2]``,
    ``goal_log_prob [G]``, ``goal_agent [G]`` (row in the batch), ``goal_batch [G]``,
    ``goal_frame [N, 3]`` and ``target_mask [N]``."""
    agent = batch["agent"]
    if cache is None:  # rows attached to the graphs: agent["tap_<name>"] is field "tap/<name>"
        fields = {
            key[len(PREFIX) :].replace("_", "/", 1): agent[key]
            for key in agent.keys()
            if key.startswith(PREFIX)
        }
    else:
        fields = batch_cache_rows(batch, cache)
    records = {
        name: TapRecord(fields[f"tap/{name}"].float(), fields[f"mask/{name}"]) for name in taps
    }
    out = {name: fields[f"out/{name}"].float() for name in OUTPUTS}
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
            goal_frame=fields["out/goal_frame"].float(),
            target_mask=fields["out/target_mask"].bool(),
        )
    return {"taps": records, "out": out}
