"""Tests for fokd_pyg/distill/teacher_annotated.py: cached teacher rows attached to the
graphs (the round trip through a batch is in test_teacher_cache.py)."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.distill.teacher_annotated import (
    OUTPUTS,
    PREFIX,
    TeacherAnnotated,
    batch_cache_rows,
    teacher_outputs_from_batch,
)
from fokd_pyg.distill.teacher_cache import TeacherCache
from fokd_pyg.graph import build_graph


class _Cache:
    """Rows of ``agents`` agents per graph, with a value that names the graph."""

    def __init__(self, agents: list[int]) -> None:
        self.agents = agents

    def __len__(self) -> int:
        return len(self.agents)

    def rows(self, index: int) -> dict[str, torch.Tensor]:
        return {"out/pi": torch.full((self.agents[index], 6), float(index))}

    def goal_rows(self, index: int) -> Any:
        return None


def test_rows_are_attached_as_fresh_tensors_and_mismatches_are_refused() -> None:
    graphs = [build_graph(s) for s in SyntheticTown(scenes=3, seed=4)]
    cache = _Cache([g["agent"].num_nodes for g in graphs])
    annotated = TeacherAnnotated(graphs, cache)  # type: ignore[arg-type]
    second = annotated[1]["agent"][PREFIX + "out_pi"]
    assert second.shape == (graphs[1]["agent"].num_nodes, 6) and bool((second == 1).all())
    second.zero_()  # a fresh tensor: the cache is untouched
    assert bool((annotated[1]["agent"][PREFIX + "out_pi"] == 1).all())
    with pytest.raises(ValueError, match="teacher cache has 2 graphs, dataset 3"):
        TeacherAnnotated(graphs, _Cache([1, 1]))  # type: ignore[arg-type]
    wrong = TeacherAnnotated(graphs, _Cache([n + 1 for n in cache.agents]))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="rows of graph 0 .* do not match its agents"):
        wrong[0]


def _numbered_cache(graphs: list[Any]) -> TeacherCache:
    """A cache whose row ``r`` holds ``r`` in every entry (so order errors show)."""
    counts = torch.tensor([g["agent"].num_nodes for g in graphs])
    ptr = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)])
    rows = torch.arange(int(ptr[-1]), dtype=torch.float32)
    fields = {
        "tap/global": rows[:, None].expand(-1, 4).half(),
        "mask/global": torch.ones(rows.numel(), dtype=torch.bool),
        "out/loc": rows.view(-1, 1, 1, 1).expand(-1, 6, 3, 2).half(),
        "out/scale": torch.ones(rows.numel(), 6, 3, 2).half(),
        "out/pi": rows[:, None].expand(-1, 6).half(),
    }
    return TeacherCache(fields, ptr, {"k": 1})


def test_rows_gathered_per_batch_equal_the_attached_rows_in_a_shuffled_batch() -> None:
    graphs = [build_graph(s) for s in SyntheticTown(scenes=7, seed=2)]
    cache = _numbered_cache(graphs)
    order = [5, 0, 3, 6, 1]
    indexed = TeacherAnnotated(graphs, cache, attach_rows=False)
    attached = TeacherAnnotated(graphs, cache)
    assert not any(k.startswith(PREFIX) for k in indexed[2]["agent"].keys())
    gathered_batch = Batch.from_data_list([indexed[i] for i in order])
    attached_batch = Batch.from_data_list([attached[i] for i in order])
    gathered = teacher_outputs_from_batch(gathered_batch, ["global"], cache)
    read = teacher_outputs_from_batch(attached_batch, ["global"])
    for name in OUTPUTS:
        assert torch.equal(gathered["out"][name], read["out"][name]), name
    assert torch.equal(gathered["taps"]["global"].value, read["taps"]["global"].value)
    # by hand: the batch's first agent is the first agent of graph 5
    first_row = int(cache.ptr[5])
    assert gathered["out"]["pi"][0, 0].item() == first_row
    expected = torch.cat([torch.arange(int(cache.ptr[i]), int(cache.ptr[i + 1])) for i in order])
    assert torch.equal(gathered["out"]["loc"][:, 0, 0, 0], expected.float())
    # one graph, unbatched
    single = teacher_outputs_from_batch(indexed[3], ["global"], cache)
    assert torch.equal(single["out"]["pi"][:, 0], torch.arange(*cache.ptr[3:5].tolist()).float())


def test_gathering_refuses_a_graph_whose_rows_do_not_match_naming_its_scene() -> None:
    graphs = [build_graph(s) for s in SyntheticTown(scenes=3, seed=4)]
    cache = _numbered_cache(graphs)
    cache.ptr = cache.ptr.clone()
    cache.ptr[1] += 1  # graph 0 one row more, graph 1 one fewer
    batch = Batch.from_data_list(
        [TeacherAnnotated(graphs, cache, attach_rows=False)[i] for i in (1, 2)]
    )
    with pytest.raises(ValueError, match=rf"rows of graph 1 \({graphs[1].scene_id}\) do not match"):
        batch_cache_rows(batch, cache)
