"""fokd_pyg/nn/lanegcn/lane_graph.py: lane nodes, dilated relations, edge checks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from scipy import sparse
from torch_geometric.data import HeteroData
from torch_geometric.loader import DataLoader
from torch_geometric.nn import RGCNConv

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.lanegcn import LaneGCN
from fokd_pyg.nn.lanegcn.lane_graph import (
    check_lane_edges,
    dilated_relations,
    lane_nodes,
    lane_relations,
    relation_names,
    successor_powers,
)
from fokd_pyg.scene import Scene, TurnDirection


def _pairs(edge_index: torch.Tensor) -> set[tuple[int, int]]:
    return {(int(a), int(b)) for a, b in edge_index.t()}


def _chain(num: int, extra: dict[str, list[tuple[int, int]]] | None = None) -> HeteroData:
    """``num`` lane nodes in a chain ``0 -> 1 -> ... -> num - 1`` (successor edges)."""
    data = HeteroData()
    data["agent"].x = torch.zeros(1, 2, 2)
    data["lane"].num_nodes = num
    succ = torch.tensor([[i, i + 1] for i in range(num - 1)], dtype=torch.long).t()
    data["lane", "successor", "lane"].edge_index = succ.reshape(2, -1)
    for rel, pairs in (extra or {}).items():
        data["lane", rel, "lane"].edge_index = torch.tensor(pairs, dtype=torch.long).t()
    return data


def _relation(edge_index: torch.Tensor, edge_type: torch.Tensor, name: str, scales: int):
    return _pairs(edge_index[:, edge_type == relation_names(scales).index(name)])


def test_relation_names_order() -> None:
    assert relation_names(2) == ["pre0", "suc0", "pre1", "suc1", "left", "right"]
    assert len(relation_names(6)) == 14


def test_three_lane_chain_pins_pre_and_suc() -> None:
    # three segments a -> b -> c; each "pre" message flows from a node's predecessor
    # (a node reads the node before it), each "suc" message from its successor
    data = _chain(3, {"left": [(1, 0)], "right": [(0, 1)]})
    edge_index, edge_type = lane_relations(data, num_scales=2)
    assert _relation(edge_index, edge_type, "pre0", 2) == {(0, 1), (1, 2)}  # (source, reader)
    assert _relation(edge_index, edge_type, "suc0", 2) == {(1, 0), (2, 1)}
    assert _relation(edge_index, edge_type, "pre1", 2) == {(0, 2)}
    assert _relation(edge_index, edge_type, "suc1", 2) == {(2, 0)}
    # left edge (1, 0): segment 0 is segment 1's left neighbour, and segment 1 reads it
    assert _relation(edge_index, edge_type, "left", 2) == {(0, 1)}
    assert _relation(edge_index, edge_type, "right", 2) == {(1, 0)}

    # through the convolution: with only W_pre0 = I, b's output is a's feature
    conv = RGCNConv(1, 1, num_relations=6, aggr="add", bias=False)
    with torch.no_grad():
        conv.weight.zero_()
        conv.root.zero_()
        conv.weight[relation_names(2).index("pre0")] = 1.0
    x = torch.tensor([[1.0], [10.0], [100.0]])  # a, b, c
    assert conv(x, edge_index, edge_type).view(-1).tolist() == [0.0, 1.0, 10.0]
    with torch.no_grad():
        conv.weight.zero_()
        conv.weight[relation_names(2).index("suc0")] = 1.0
    assert conv(x, edge_index, edge_type).view(-1).tolist() == [10.0, 100.0, 0.0]


def test_without_lateral_edges_only_left_and_right_are_empty() -> None:
    data = _chain(3, {"left": [(1, 0)], "right": [(0, 1)]})
    full = lane_relations(data, num_scales=2)
    index, types = lane_relations(data, num_scales=2, lateral=False)
    for name in relation_names(2):
        want = set() if name in ("left", "right") else _relation(*full, name, 2)
        assert _relation(index, types, name, 2) == want
    assert index.shape[1] == full[0].shape[1] - 2


def _scipy_powers(edge_index: np.ndarray, num: int, scales: int) -> list[set[tuple[int, int]]]:
    """The official construction: a boolean CSR matrix squared ``scales - 1`` times."""
    mat = sparse.csr_matrix(
        (np.ones(edge_index.shape[1], bool), (edge_index[0], edge_index[1])), shape=(num, num)
    )
    out = []
    for k in range(scales):
        if k:
            mat = mat @ mat
        coo = mat.tocoo()
        out.append({(int(a), int(b)) for a, b, v in zip(coo.row, coo.col, coo.data) if v})
    return out


def _dense_powers(edge_index: torch.Tensor, num: int, scales: int) -> list[set[tuple[int, int]]]:
    adj = torch.zeros(num, num, dtype=torch.float64)
    adj[edge_index[0], edge_index[1]] = 1.0
    out = []
    for k in range(scales):
        power = torch.linalg.matrix_power(adj, 2**k)
        out.append(_pairs(power.nonzero().t()))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_dilated_relations_equal_repeated_squaring(seed: int) -> None:
    rng = np.random.default_rng(seed)
    num = int(rng.integers(1, 60))
    # chains (lanes) plus random branches, duplicates and self-loops
    chain = np.array([[i, i + 1] for i in range(num - 1) if rng.random() < 0.85]).reshape(-1, 2)
    extra = rng.integers(0, num, (int(rng.integers(0, 2 * num)), 2))
    edges = np.concatenate([chain, extra, extra[:3]]).T.astype(np.int64)
    ours = dilated_relations(torch.from_numpy(edges), num, 6)
    scipy_ref = _scipy_powers(edges, num, 6)
    dense_ref = _dense_powers(torch.from_numpy(edges), num, 6)
    for k in range(6):
        assert _pairs(ours[k]) == scipy_ref[k] == dense_ref[k], k
        keys = ours[k][0] * num + ours[k][1]
        assert torch.equal(keys, torch.unique(keys))  # unique and sorted


def test_dilated_relations_of_a_batch_are_the_scenes_ones() -> None:
    a = torch.tensor([[0, 1, 2, 3], [1, 2, 3, 4]])
    b = torch.tensor([[0, 1, 1], [1, 2, 0]])
    batch = torch.cat([a, b + 5], dim=1)
    for k, (both, first, second) in enumerate(
        zip(dilated_relations(batch, 8, 4), dilated_relations(a, 5, 4), dilated_relations(b, 3, 4))
    ):
        assert _pairs(both) == _pairs(first) | _pairs(second + 5), k


def test_dilated_relations_empty() -> None:
    out = dilated_relations(torch.zeros(2, 0, dtype=torch.long), 0, 6)
    assert len(out) == 6 and all(e.shape == (2, 0) for e in out)
    out = dilated_relations(torch.zeros(2, 0, dtype=torch.long), 4, 3)
    assert all(e.shape == (2, 0) for e in out)


def test_lane_nodes_are_segment_midpoints() -> None:
    scene = Scene(
        scene_id="nodes",
        positions=np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]], np.float32),
        valid=np.ones((1, 3), bool),
        agent_type=np.zeros(1, np.int64),
        focal=0,
        historical_steps=2,
        lane_start=np.array([[1.0, 2.0], [3.0, 2.0]], np.float32),
        lane_vector=np.array([[2.0, 0.0], [0.0, -1.0]], np.float32),
        lane_id=np.array([7, 8]),
        is_intersection=np.array([True, False]),
        turn_direction=np.array([TurnDirection.LEFT, TurnDirection.RIGHT]),
        traffic_control=np.array([False, True]),
    )
    nodes = lane_nodes(build_graph(scene))  # the scene frame: origin (1, 0), x along +x
    assert torch.allclose(nodes.ctr, torch.tensor([[1.0, 2.0], [2.0, 1.5]]))
    assert torch.allclose(nodes.feat, torch.tensor([[2.0, 0.0], [0.0, -1.0]]))
    assert nodes.meta.tolist() == [[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 1.0, 0.0]]
    assert nodes.batch.tolist() == [0, 0]


def test_edge_to_a_missing_node_is_refused(make_scene: Callable[..., Scene]) -> None:
    graph = build_graph(make_scene(0, sid="bad-scene"))
    num = graph["lane"].num_nodes
    check_lane_edges(graph)
    graph["lane", "left", "lane"].edge_index = torch.tensor([[0, 3], [1, num]])
    with pytest.raises(ValueError, match=rf"'bad-scene'.*'left'.*3 -> {num}"):
        check_lane_edges(graph)


def test_edge_to_a_missing_node_is_refused_in_a_batch(make_scene: Callable[..., Scene]) -> None:
    graphs = [build_graph(make_scene(i, sid=f"s{i}")) for i in range(3)]
    check_lane_edges(next(iter(DataLoader(graphs, batch_size=3))))
    # scene 0's edge to its node L_0 lands on scene 1's first node once collated
    graphs[0]["lane", "successor", "lane"].edge_index = torch.tensor(
        [[0], [graphs[0]["lane"].num_nodes]]
    )
    with pytest.raises(ValueError, match=r"scene 's0'.*'successor'"):
        check_lane_edges(next(iter(DataLoader(graphs, batch_size=3))))
    graphs[0] = build_graph(make_scene(0, sid="s0"))
    graphs[2]["lane", "right", "lane"].edge_index = torch.tensor(
        [[graphs[2]["lane"].num_nodes + 4], [0]]
    )
    with pytest.raises(ValueError, match=r"scene 's2'.*'right'"):
        check_lane_edges(next(iter(DataLoader(graphs, batch_size=3))))


def test_stored_dilations_are_read_and_give_the_same_outputs(
    make_scene: Callable[..., Scene],
    make_batch: Callable[..., object],
    make_model: Callable[..., LaneGCN],
) -> None:
    """Graphs built with LaneGCN's ``graph_options`` store the powers of S; the model
    reads them (they equal what it computes on the batch) and outputs the same."""
    scenes = [make_scene(0), make_scene(1, num_agents=8), make_scene(2)]
    options = LaneGCN.graph_options()
    assert options == {"lane_dilations": 6}
    plain, stored = make_batch(scenes), make_batch(scenes, **options)
    assert ("lane", "successor_32", "lane") in stored.edge_types  # type: ignore[attr-defined]
    assert ("lane", "successor_2", "lane") not in plain.edge_types  # type: ignore[attr-defined]
    computed, read = successor_powers(plain, 6), successor_powers(stored, 6)  # type: ignore[arg-type]
    assert len(read) == 6 and any(p.shape[1] for p in read[1:])
    for a, b in zip(computed, read, strict=True):
        assert torch.equal(a, b)
    model = make_model("map")
    with torch.no_grad():
        out_plain, out_stored = model(plain), model(stored)
    for key in ("loc", "pi"):
        assert torch.equal(out_plain[key], out_stored[key]), key
    # a model with more scales than stored computes them itself
    assert len(successor_powers(stored, 7)) == 7  # type: ignore[arg-type]
