"""Tests for fokd_pyg/graph.py: Scene -> HeteroData."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.graph import build_graph, mapless, scene_frame
from fokd_pyg.scene import Scene


def straight_scene(
    lane_starts: list[tuple[float, float]] | None = None, t_obs: int = 4, t_fut: int = 3
) -> Scene:
    """Agent 0 drives +y at 1 m/step from (10, 0); agent 1 sits at (10, 30); agent 2 is
    observed only at steps 0-1 (not at the current step)."""
    t = t_obs + t_fut
    steps = np.arange(t, dtype=np.float64)
    pos = np.zeros((3, t, 2))
    pos[0, :, 0] = 10.0
    pos[0, :, 1] = steps - (t_obs - 1)
    pos[1] = (10.0, 30.0)
    pos[1, :, 0] += 0.5 * steps  # moving +x
    pos[2] = (-40.0, 0.0)
    valid = np.ones((3, t), bool)
    valid[2, 2:] = False
    starts = np.array(lane_starts if lane_starts is not None else [(10.0, 0.0)], np.float32)
    n = len(starts)
    return Scene(
        scene_id="hand",
        positions=pos.astype(np.float32),
        valid=valid,
        agent_type=np.array([0, 0, 1]),
        focal=0,
        historical_steps=t_obs,
        lane_start=starts.reshape(n, 2),
        lane_vector=np.tile(np.array([[0.0, 2.0]], np.float32), (n, 1)),
        lane_id=np.arange(n),
        is_intersection=np.zeros(n, bool),
        turn_direction=np.zeros(n, np.int64),
        traffic_control=np.zeros(n, bool),
    )


def test_scene_frame_follows_reference_agent() -> None:
    scene = straight_scene()
    origin, theta = scene_frame(scene)
    np.testing.assert_allclose(origin, [10.0, 0.0])
    assert theta == pytest.approx(math.pi / 2)
    g = build_graph(scene)
    # the focal agent now sits at the origin heading +x
    np.testing.assert_allclose(g["agent"].pos[0, -1].numpy(), [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(g["agent"].x[0, 1:].numpy(), [[1.0, 0.0]] * 3, atol=1e-6)
    np.testing.assert_allclose(g["agent"].y[0].numpy(), [[1, 0], [2, 0], [3, 0]], atol=1e-5)
    assert g["agent"].heading[0].item() == pytest.approx(0.0, abs=1e-6)
    # agent 1 moves +x in the world = -y in the scene frame
    assert g["agent"].heading[1].item() == pytest.approx(-math.pi / 2, abs=1e-5)


def test_masks_follow_hivt_conventions() -> None:
    scene = straight_scene(t_obs=5, t_fut=2)
    scene.valid[1, 1] = False  # a gap in agent 1's history
    g = build_graph(scene)
    bos, pad, x = g["agent"].bos_mask, g["agent"].padding_mask, g["agent"].x
    assert bos[0].tolist() == [True, False, False, False, False]
    assert bos[1].tolist() == [True, False, True, False, False]
    assert torch.equal(x[1, 1], torch.zeros(2)) and torch.equal(x[1, 2], torch.zeros(2))
    assert x[1, 3].abs().sum() > 0
    # agent 2 is unobserved at the current step: its whole future is masked, y is zero
    assert pad[2, 5:].all() and torch.equal(g["agent"].y[2], torch.zeros(2, 2))
    assert not pad[0].any()


def test_single_observation_masks_future_and_zero_heading() -> None:
    scene = straight_scene()
    scene.valid[1, :3] = False  # observed only at the current step among history
    g = build_graph(scene)
    assert g["agent"].padding_mask[1, 4:].all()
    assert g["agent"].heading[1].item() == 0.0


def test_agents_without_history_are_dropped_and_indices_remapped() -> None:
    scene = straight_scene()
    scene.valid[1, :4] = False  # agent 1 appears only in the future
    g = build_graph(scene)
    assert g["agent"].num_nodes == 2
    assert g["agent"].track_index.tolist() == [0, 2]
    assert g["agent"].focal_index.tolist() == [0]


def test_lane_edges_radius_is_strict_and_only_current_agents() -> None:
    # agent 0 at (10, 0), agent 1 at (11.5, 30) at the current step, agent 2 absent now
    lanes = [(10.0, 0.0), (10.0, 50.0), (10.0, -49.999), (11.5, 80.0), (-40.0, 0.0)]
    g = build_graph(straight_scene(lanes), radius=50.0, prune_lanes=False)
    edges = set(map(tuple, g["lane", "to", "agent"].edge_index.t().tolist()))
    # lane 1 is exactly 50 m from agent 0: excluded (strict); 20.06 m from agent 1: included.
    # lane 3 is exactly 50 m from agent 1: excluded.
    assert edges == {(0, 0), (0, 1), (1, 1), (2, 0)}
    # lane 4 sits on agent 2, which is not observed now: no edge; 3 and 4 pruned by default
    pruned = build_graph(straight_scene(lanes), radius=50.0)
    assert pruned["lane"].num_nodes == 3


def test_lane_features_in_scene_frame() -> None:
    g = build_graph(straight_scene([(10.0, 2.0)]))
    np.testing.assert_allclose(g["lane"].position[0].numpy(), [2.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(g["lane"].vector[0].numpy(), [2.0, 0.0], atol=1e-6)


def test_proxies_one_per_observed_displacement_and_no_self_links() -> None:
    scene = straight_scene()
    g = build_graph(scene)
    # agents 0 and 1: 3 displacements each; agent 2: one (steps 0->1)
    assert g["proxy"].num_nodes == 7
    src = g["proxy"].agent_index
    assert sorted(src.tolist()) == [0, 0, 0, 1, 1, 1, 2]
    e = g["proxy", "to", "agent"].edge_index
    assert (src[e[0]] != e[1]).all()
    # agent 0 sees agent 1's 3 proxies (30 m away) and agent 2's (50 m away: excluded)
    assert sorted(src[e[0][e[1] == 0]].tolist()) == [1, 1, 1]
    # each proxy vector is the displacement that ends at time_step
    ts = g["proxy"].time_step
    x = g["agent"].x
    np.testing.assert_allclose(g["proxy"].vector.numpy(), x[src, ts].numpy(), atol=1e-6)
    np.testing.assert_allclose(
        (g["proxy"].position + g["proxy"].vector).numpy(), g["agent"].pos[src, ts].numpy(), 1e-6
    )
    assert torch.equal(g["proxy"].agent_type, g["agent"].type[src])


def test_proxy_stride_keeps_latest_displacement() -> None:
    g = build_graph(straight_scene(t_obs=7), proxy_stride=3)
    steps = g["proxy"].time_step[g["proxy"].agent_index == 0].tolist()
    assert sorted(steps) == [3, 6]


def _random_scene(rng: np.random.Generator, n: int = 6, lanes: int = 40) -> Scene:
    pos = np.cumsum(rng.normal(scale=2.0, size=(n, 50, 2)), axis=1) + rng.uniform(
        -30, 30, (n, 1, 2)
    )
    valid = rng.random((n, 50)) > 0.15
    valid[0] = True
    return Scene(
        scene_id="rand",
        positions=pos.astype(np.float32),
        valid=valid,
        agent_type=rng.integers(0, 3, n),
        focal=0,
        historical_steps=20,
        av=None,
        lane_start=rng.uniform(-60, 60, (lanes, 2)).astype(np.float32),
        lane_vector=rng.normal(size=(lanes, 2)).astype(np.float32),
        lane_id=np.arange(lanes) // 4,
        is_intersection=rng.random(lanes) > 0.5,
        turn_direction=rng.integers(0, 3, lanes),
        traffic_control=rng.random(lanes) > 0.5,
    )


def test_rigid_motion_of_world_leaves_graph_unchanged() -> None:
    rng = np.random.default_rng(1)
    scene = _random_scene(rng)
    g = build_graph(scene)
    angle, shift = rng.uniform(-np.pi, np.pi), rng.uniform(-1e3, 1e3, 2)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    moved = _random_scene(np.random.default_rng(1))
    moved.positions = (scene.positions.astype(np.float64) @ rot.T + shift).astype(np.float32)
    moved.lane_start = (scene.lane_start.astype(np.float64) @ rot.T + shift).astype(np.float32)
    moved.lane_vector = (scene.lane_vector.astype(np.float64) @ rot.T).astype(np.float32)
    h = build_graph(moved)
    for store, key in [
        ("agent", "x"),
        ("agent", "pos"),
        ("agent", "y"),
        ("lane", "position"),
        ("lane", "vector"),
        ("proxy", "position"),
    ]:
        torch.testing.assert_close(h[store][key], g[store][key], atol=2e-3, rtol=1e-4)
    for edge_type in g.edge_types:
        assert torch.equal(h[edge_type].edge_index, g[edge_type].edge_index)
    # headings change only through the frame: they are equal in the scene frame
    torch.testing.assert_close(h["agent"].heading, g["agent"].heading, atol=1e-3, rtol=0)


def test_changing_the_future_changes_only_y() -> None:
    rng = np.random.default_rng(2)
    scene = _random_scene(rng)
    g = build_graph(scene)
    changed = _random_scene(np.random.default_rng(2))
    changed.positions[:, 20:] += rng.normal(scale=5.0, size=changed.positions[:, 20:].shape)
    h = build_graph(changed)
    for store in g.node_types:
        for key, value in g[store].items():
            if key == "y":
                assert not torch.allclose(h[store][key], value)
            elif key == "num_nodes":
                assert h[store][key] == value
            else:
                assert torch.equal(h[store][key], value), (store, key)
    for edge_type in g.edge_types:
        assert torch.equal(h[edge_type].edge_index, g[edge_type].edge_index)


def test_collation_offsets_and_metadata() -> None:
    rng = np.random.default_rng(3)
    scenes = [_random_scene(rng, n=n) for n in (4, 7, 5)]
    for i, s in enumerate(scenes):
        s.scene_id = f"s{i}"
        s.focal = 1 if i == 1 else 0
        s.valid[s.focal] = True
    graphs = [build_graph(s) for s in scenes]
    batch = next(iter(DataLoader(graphs, batch_size=3)))
    counts = [g["agent"].num_nodes for g in graphs]
    offsets = np.cumsum([0, *counts[:-1]])
    assert batch.scene_id == ["s0", "s1", "s2"]
    expected_focal = [o + int(g["agent"].focal_index) for o, g in zip(offsets, graphs)]
    assert batch["agent"].focal_index.tolist() == expected_focal
    assert batch["agent"].is_focal.nonzero().flatten().tolist() == expected_focal
    proxy_src = torch.cat([g["proxy"].agent_index + o for g, o in zip(graphs, offsets)])
    assert torch.equal(batch["proxy"].agent_index, proxy_src)
    lane_counts = np.cumsum([0, *[g["lane"].num_nodes for g in graphs[:-1]]])
    expected = torch.cat(
        [
            g["lane", "to", "agent"].edge_index + torch.tensor([[lo], [ao]])
            for g, lo, ao in zip(graphs, lane_counts, offsets)
        ],
        dim=1,
    )
    assert torch.equal(batch["lane", "to", "agent"].edge_index, expected)


def test_mapless_view_drops_lanes_only() -> None:
    g = build_graph(straight_scene())
    m = mapless(g)
    assert "lane" not in m.node_types and ("lane", "to", "agent") not in m.edge_types
    assert "lane" in g.node_types  # the original is untouched
    assert torch.equal(m["proxy"].position, g["proxy"].position)


def test_lane_graph_edges_are_remapped_after_pruning() -> None:
    lanes = [(10.0, 0.0), (-300.0, 0.0), (10.0, 2.0)]
    scene = straight_scene(lanes)
    scene.lane_edges = {"successor": np.array([[0, 1], [1, 2]])}
    g = build_graph(scene)
    assert g["lane"].num_nodes == 2  # lane 1 is far from every agent
    assert g["lane", "successor", "lane"].edge_index.shape == (2, 0)
    # relations the source lacks are present and empty, so batches never drop them
    assert g["lane", "left", "lane"].edge_index.shape == (2, 0)
    scene.lane_edges = {"successor": np.array([[0], [2]])}
    g = build_graph(scene)
    assert g["lane", "successor", "lane"].edge_index.tolist() == [[0], [1]]


def test_lane_dilations_store_the_powers_of_the_kept_successor_pattern() -> None:
    # a chain 0 -> 1 -> 2 -> 3 -> 4 of lanes near the agents, and a far lane 5 after 4
    lanes = [(5.0 + 2.0 * i, 0.0) for i in range(5)] + [(-300.0, 0.0)]
    scene = straight_scene(lanes)
    scene.lane_edges = {"successor": np.array([[0, 1, 2, 3, 4], [1, 2, 3, 4, 5]])}
    plain = build_graph(scene)
    assert ("lane", "successor_2", "lane") not in plain.edge_types
    g = build_graph(scene, lane_dilations=3)
    assert g["lane"].num_nodes == 5
    assert g["lane", "successor_2", "lane"].edge_index.tolist() == [[0, 1, 2], [2, 3, 4]]
    assert g["lane", "successor_4", "lane"].edge_index.tolist() == [[0], [4]]
    assert ("lane", "successor_8", "lane") not in g.edge_types
    batch = next(iter(DataLoader([g, g], batch_size=2)))  # collated with node offsets
    assert batch["lane", "successor_4", "lane"].edge_index.tolist() == [[0, 5], [4, 9]]


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="radius"):
        build_graph(straight_scene(), radius=0)
    with pytest.raises(ValueError, match="proxy_stride"):
        build_graph(straight_scene(), proxy_stride=0)
