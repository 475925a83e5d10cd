"""Tests for fokd_pyg/distill/teacher_annotated.py: cached teacher rows attached to the
graphs (the round trip through a batch is in test_teacher_cache.py)."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.distill.teacher_annotated import PREFIX, TeacherAnnotated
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
