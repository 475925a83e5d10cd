"""Shared fixtures of the DenseTNT tests: two synthetic scenes as graphs and a batch."""

from __future__ import annotations

import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.data.registry import open_source
from fokd_pyg.graph import SceneGraph, build_graph

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def graphs() -> list[SceneGraph]:
    """The two scenes of ``synthetic:scenes=2`` as graphs (lanes and proxies)."""
    source = open_source("synthetic:scenes=2")
    return [build_graph(source[i]) for i in range(len(source))]


@pytest.fixture()
def batch(graphs: list[SceneGraph]) -> Batch:
    """Both scenes in one batch."""
    return Batch.from_data_list(graphs)
