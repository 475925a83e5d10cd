"""Tests for fokd_pyg/nn/track_mlp.py: lane routes, the map attention's edge filter,
node attributes and the route-following modes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.nn.track_mlp import TrackMLP, lane_routes, node_attributes
from fokd_pyg.scene import Scene


def _fork_scene(agent_y: float = 0.0, lanes: bool = True) -> Scene:
    """One agent driving +x at 1 m per step, at ``(0, agent_y)`` at the current step; a
    trunk lane along +x from ``x = -20`` forks at ``x = 10`` into a lane going on along
    +x and one going +y."""
    track = np.stack([np.arange(-19.0, 31.0), np.full(50, agent_y)], 1)
    scene = Scene(
        scene_id="fork",
        positions=track[None],
        valid=np.ones((1, 50), bool),
        agent_type=np.zeros(1, np.int64),
        focal=0,
        historical_steps=20,
    )
    if not lanes:
        return scene.validate()
    trunk = [(x, 0.0, 2.0, 0.0) for x in range(-20, 10, 2)]  # 15 segments, lane 0
    ahead = [(x, 0.0, 2.0, 0.0) for x in range(10, 40, 2)]  # 15 segments, lane 1
    left = [(10.0, y, 0.0, 2.0) for y in range(0, 30, 2)]  # 15 segments, lane 2
    segs = np.array(trunk + ahead + left, np.float32)
    lane_id = np.repeat(np.arange(3), 15)
    succ = [(i, i + 1) for i in range(45) if i % 15 != 14] + [(14, 15), (14, 30)]
    scene.lane_start, scene.lane_vector = segs[:, :2], segs[:, 2:]
    scene.lane_id = lane_id.astype(np.int64)
    scene.is_intersection = lane_id > 0
    scene.turn_direction = np.where(lane_id == 2, 1, 0).astype(np.int64)
    scene.traffic_control = np.zeros(45, bool)
    scene.lane_edges = {"successor": np.array(succ, np.int64).T}
    return scene.validate()


def _batch(*scenes: Scene) -> Batch:
    return Batch.from_data_list([build_graph(s, prune_lanes=False) for s in scenes])


def test_lane_routes_follow_each_branch_of_the_fork() -> None:
    scene = _fork_scene()
    scene.positions[0, :, 0] += 0.5  # on the segment starting at x = 0
    batch = _batch(scene)
    agent = batch["agent"]
    points, valid = lane_routes(batch, agent.pos[:, 19], agent.heading, 3, 12)
    assert valid.tolist() == [[True, True, False]]  # two successors at the fork
    # five segments to the fork, then on along +x or up along +y (agent frame)
    straight = [[2.0 * k - 0.5, 0.0] for k in range(12)]
    turn = [[2.0 * k - 0.5, 0.0] for k in range(6)] + [[9.5, 2.0 * k] for k in range(1, 7)]
    torch.testing.assert_close(points[0, 0], torch.tensor(straight), atol=1e-4, rtol=0)
    torch.testing.assert_close(points[0, 1], torch.tensor(turn), atol=1e-4, rtol=0)
    assert points[0, 2].abs().sum() == 0  # a route that does not exist is zero
    # a route that runs out of lane repeats its last point
    points, _ = lane_routes(batch, agent.pos[:, 19], agent.heading, 2, 30)
    assert points[0, 0, -1].tolist() == pytest.approx([37.5, 0.0], abs=1e-4)
    assert points[0, 0, -2].tolist() == pytest.approx([37.5, 0.0], abs=1e-4)


def test_lane_routes_start_on_every_lane_the_agent_may_be_on() -> None:
    scene = _fork_scene()
    scene.positions[0, :, 0] += 9.0  # at (9, 0): the trunk's last segment, 1 m before lane 1
    batch = _batch(scene)
    agent = batch["agent"]
    points, valid = lane_routes(batch, agent.pos[:, 19], agent.heading, 3, 4)
    # the trunk first (0 m away), then lane 1 (1 m); the left lane points 90 degrees off
    assert valid.tolist() == [[True, True, False]]
    trunk = [[-1.0, 0.0], [1.0, 0.0], [3.0, 0.0], [5.0, 0.0]]
    torch.testing.assert_close(points[0, 0], torch.tensor(trunk), atol=1e-4, rtol=0)
    torch.testing.assert_close(points[0, 1], torch.tensor(trunk[1:] + [[7.0, 0.0]]))


def test_lane_routes_need_an_aligned_lane_close_by() -> None:
    far = _batch(_fork_scene(agent_y=5.0))  # 5 m beside the trunk
    agent = far["agent"]
    _, valid = lane_routes(far, agent.pos[:, 19], agent.heading, 3, 8)
    assert not valid.any()
    # two scenes in one batch: the segment indices of the second are offset
    both = _batch(_fork_scene(agent_y=5.0), _fork_scene())
    agent = both["agent"]
    _, valid = lane_routes(both, agent.pos[:, 19], agent.heading, 3, 8)
    assert valid.tolist() == [[False, False, False], [True, True, False]]


def test_node_attributes() -> None:
    batch = _batch(_fork_scene())
    lanes = node_attributes(batch, "lane", 20)
    assert lanes.shape == (45, 4)
    assert lanes[:15].sum() == 0 and lanes[30:, 2].eq(1).all() and lanes[15:30, 2].eq(0).all()
    assert lanes[15:, 0].eq(1).all()
    proxies = node_attributes(batch, "proxy", 20)
    assert proxies.shape == (batch["proxy"].num_nodes, 4)


def _outputs(model: TrackMLP, batch: Batch) -> torch.Tensor:
    model.eval()
    with torch.no_grad():
        return model(batch)["loc"]


def test_map_attention_ignores_lanes_behind_and_oncoming() -> None:
    torch.manual_seed(0)
    model = TrackMLP("map", routes=0)
    scene = _fork_scene()
    base = _outputs(model, _batch(scene))
    # add an oncoming lane beside the agent and a lane 30 m behind it
    extra = np.array([[30.0, 4.0, -2.0, 0.0], [-30.0, 0.0, 2.0, 0.0]], np.float32)
    scene.lane_start = np.concatenate([scene.lane_start, extra[:, :2]])
    scene.lane_vector = np.concatenate([scene.lane_vector, extra[:, 2:]])
    scene.lane_id = np.concatenate([scene.lane_id, [3, 4]])
    scene.is_intersection = np.concatenate([scene.is_intersection, [False, False]])
    scene.turn_direction = np.concatenate([scene.turn_direction, [0, 0]])
    scene.traffic_control = np.concatenate([scene.traffic_control, [False, False]])
    torch.testing.assert_close(_outputs(model, _batch(scene)), base)
    # a lane ahead that faces the agent's way does change the prediction
    scene.lane_vector[-2] = [2.0, 0.0]
    assert not torch.allclose(_outputs(model, _batch(scene)), base)


def test_modes_read_the_routes_of_the_map_model() -> None:
    torch.manual_seed(0)
    teacher = build_backbone("track-mlp", "map")
    assert teacher.routes == 3 and teacher.route_encoder is not None
    student = build_backbone("track-mlp", "mapless")
    assert student.routes == 0 and student.route_encoder is None
    batch = _batch(_fork_scene())
    loc = _outputs(teacher, batch)
    assert loc.shape == (1, 6, 30, 2)
    # zeroing the route encoder's output layer changes only what the routes add
    with torch.no_grad():
        teacher.route_encoder[-1].weight.zero_()
        teacher.route_encoder[-1].bias.zero_()
    assert not torch.allclose(_outputs(teacher, batch), loc)
    # the student reads proxies only: lanes in the batch change nothing
    torch.testing.assert_close(_outputs(student, batch), _outputs(student, mapless(batch)))


def test_track_mlp_checks_its_arguments() -> None:
    with pytest.raises(ValueError, match="input"):
        TrackMLP("roads")
    with pytest.raises(ValueError, match="divisible"):
        TrackMLP(embed_dim=30, heads=4)
