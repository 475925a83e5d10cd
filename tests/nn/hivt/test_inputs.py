"""Tests for fokd_pyg/nn/hivt/inputs.py: what HiVT reads from a graph (edges against brute
force, the radius cut, the proxy age, nothing modified) and the errors naming the field
and the scenes."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.nn.hivt.inputs import MAP_BLOCK_SIZE, prepare_inputs
from fokd_pyg.scene import Scene

T_OBS = 20
LANE_SIZES, PROXY_SIZES = [2, 3, 2], [6, T_OBS - 1]


def test_agent_fields_and_agent_edges_match_a_brute_force_loop(
    make_scene: Callable[..., Scene],
) -> None:
    batch = Batch.from_data_list([build_graph(make_scene(s)) for s in (0, 1)])
    before = {k: v.clone() for k, v in batch["agent"].items() if torch.is_tensor(v)}
    inputs = prepare_inputs(batch, "lane", T_OBS, 30.0, LANE_SIZES)
    agent = batch["agent"]
    for key, value in before.items():
        assert torch.equal(agent[key], value), key  # nothing modified
    assert torch.equal(inputs.pos, agent.pos[:, :T_OBS])
    torch.testing.assert_close(inputs.cos, torch.cos(agent.heading))
    torch.testing.assert_close(inputs.sin, torch.sin(agent.heading))
    observed = ~agent.padding_mask[:, :T_OBS]
    assert torch.equal(inputs.current, observed[:, -1])
    n = agent.num_nodes
    pairs = {
        (j, i)
        for i in range(n)
        for j in range(n)
        if i != j and agent.batch[i] == agent.batch[j] and observed[i, -1] and observed[j, -1]
    }
    assert set(map(tuple, inputs.global_edge_index.t().tolist())) == pairs
    steps = {
        (t * n + j, t * n + i)
        for t in range(T_OBS)
        for i in range(n)
        for j in range(n)
        if i != j
        and agent.batch[i] == agent.batch[j]
        and observed[i, t]
        and observed[j, t]
        and float((agent.pos[j, t] - agent.pos[i, t]).norm()) < 30.0
    }
    got = inputs.aa_edge_index.t().tolist()
    assert set(map(tuple, got)) == steps and len(got) == len(steps)
    src, dst = inputs.aa_edge_index % n, inputs.aa_edge_index[1] // n
    torch.testing.assert_close(inputs.aa_rel, agent.pos[src[0], dst] - agent.pos[src[1], dst])
    assert torch.equal(inputs.aa_dst, src[1])


def test_map_edges_are_cut_at_the_radius(make_scene: Callable[..., Scene]) -> None:
    graph = build_graph(make_scene(3))
    edges = graph["lane", "to", "agent"].edge_index
    now = graph["agent"].pos[:, T_OBS - 1]
    rel = graph["lane"].position[edges[0]] - now[edges[1]]
    wide = prepare_inputs(graph, "lane", T_OBS, 1e4, LANE_SIZES)
    assert torch.equal(wide.map_edge_index, edges)
    torch.testing.assert_close(wide.map_rel, rel)
    near = prepare_inputs(graph, "lane", T_OBS, 10.0, LANE_SIZES)
    keep = rel.norm(dim=-1) < 10.0
    assert 0 < int(keep.sum()) < edges.shape[1]
    assert torch.equal(near.map_edge_index, edges[:, keep])
    blocks = near.map_blocks
    assert blocks is not None and blocks.size == MAP_BLOCK_SIZE
    kept = int(keep.sum())  # every kept edge in one slot of a block of its target
    assert sorted(blocks.edge[blocks.valid].tolist()) == list(range(kept))
    assert torch.equal(
        blocks.edge_index[:, blocks.valid], near.map_edge_index[:, blocks.edge[blocks.valid]]
    )
    assert torch.equal(near.map_vector, graph["lane"].vector)
    codes = [graph["lane"][f] for f in ("is_intersection", "turn_direction", "traffic_control")]
    for got, want in zip(near.map_categories, codes):
        assert torch.equal(got, want.long())


def test_the_proxy_map_reads_the_age_of_every_proxy(make_scene: Callable[..., Scene]) -> None:
    graph = build_graph(make_scene(4))
    inputs = prepare_inputs(graph, "proxy", T_OBS, 50.0, PROXY_SIZES)
    kind, age = inputs.map_categories
    proxy = graph["proxy"]
    assert torch.equal(kind, proxy.agent_type.long())
    assert torch.equal(age, T_OBS - 1 - proxy.time_step.long())
    assert int(age.min()) >= 0 and int(age.max()) < T_OBS - 1


def test_bad_inputs_name_the_field_and_the_scenes(make_scene: Callable[..., Scene]) -> None:
    graph = build_graph(make_scene(5, sid="bad-scene"))
    with pytest.raises(ValueError, match=r"agent.x must be \[N, 10, 2\], got \(6, 20, 2\).*bad"):
        prepare_inputs(graph, "lane", 10, 50.0, LANE_SIZES)
    with pytest.raises(ValueError, match=r"input='map'\) is a map-based teacher.*bad-scene"):
        prepare_inputs(mapless(graph), "lane", T_OBS, 50.0, LANE_SIZES)
    broken = graph.clone()
    broken["lane"].turn_direction = broken["lane"].turn_direction + 3
    with pytest.raises(ValueError, match=r"lane.turn_direction codes must lie in \[0, 3\)"):
        prepare_inputs(broken, "lane", T_OBS, 50.0, LANE_SIZES)
    with pytest.raises(ValueError, match=r"proxy age .* codes must lie in \[0, 10\).*bad-scene"):
        prepare_inputs(graph, "proxy", T_OBS, 50.0, [6, 10])
