"""Tests for fokd_pyg/nn/vectornet/model.py: the teacher / mapless student models, their
taps, invariances, frames, length scale, map radius and training targets."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch

from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.losses import agent_frame_targets, prediction_loss
from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.nn.vectornet import VectorNet
from fokd_pyg.scene import Scene

T_OBS, T_FUT = 5, 6


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_model_taps_satisfy_the_decomposition_on_random_scenes(
    input: str,
    random_scene: Callable[..., Scene],
    batch_of: Callable,
    make_model: Callable[..., VectorNet],
) -> None:
    data = batch_of([random_scene(s, num_agents=3 + s) for s in range(3)])
    net = make_model(input)
    with TapRecorder(net) as taps:
        net(data)
    _, out = net.encode(data)
    f_global, f_a, f_m = (taps[k].value for k in ("fusion", "agent", "map"))
    rebuilt = out.agent_weight[:, None] * f_a + out.map_weight[:, None] * f_m
    torch.testing.assert_close(f_global, rebuilt, rtol=1e-5, atol=1e-6)
    mask = ~data["agent"].padding_mask[:, T_OBS - 1]
    assert all(torch.equal(taps[k].mask, mask) for k in ("agent", "map", "fusion"))
    assert taps["decoder_hidden"].value.shape == (data["agent"].num_nodes, 6, 32)


def test_output_protocol_and_input_untouched(
    random_scene: Callable[..., Scene],
    batch_of: Callable,
    make_model: Callable[..., VectorNet],
) -> None:
    data = batch_of([random_scene(4), random_scene(5)])
    before = {k: v.clone() for k, v in data["agent"].items() if torch.is_tensor(v)}
    net = make_model()
    out = net(data)
    n = data["agent"].num_nodes
    assert out["loc"].shape == (n, 6, T_FUT, 2) and out["scale"].shape == (n, 6, T_FUT, 2)
    assert out["pi"].shape == (n, 6) and (out["scale"] > 0).all()
    assert VectorNet.output_distribution == "gaussian"
    assert net.requires_map and not make_model("mapless").requires_map
    for key, value in before.items():
        assert torch.equal(data["agent"][key], value), key
    with pytest.raises(ValueError, match="VectorNet: input must be 'map' or 'mapless', got 'lane'"):
        VectorNet("lane")
    with pytest.raises(ValueError, match="future steps"):
        VectorNet(future_steps=T_FUT + 1, historical_steps=T_OBS)(data)
    with pytest.raises(ValueError, match=r"historical_steps=20\) got agent.x with 5 observed"):
        VectorNet(future_steps=T_FUT)(data)


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_a_batch_predicts_like_its_scenes_one_by_one(
    input: str,
    random_scene: Callable[..., Scene],
    batch_of: Callable,
    make_model: Callable[..., VectorNet],
) -> None:
    scenes = [random_scene(20), random_scene(21, num_agents=3), random_scene(22, lane_lengths=())]
    net = make_model(input)
    with torch.no_grad():
        together = net(batch_of(scenes))
        alone = [net(build_graph(s)) for s in scenes]
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(
            together[key], torch.cat([o[key] for o in alone]), atol=1e-5, rtol=1e-5
        )


def test_teacher_without_lane_nodes_raises_and_without_lanes_runs(
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    data = build_graph(random_scene(6, name="no-map-here"))
    with pytest.raises(ValueError, match=r"'lane'.*no-map-here"):
        make_model()(mapless(data))
    empty = random_scene(7, lane_lengths=())
    graph = build_graph(empty)
    assert graph["lane"].num_nodes == 0
    net = make_model()
    with TapRecorder(net) as taps:
        out = net(graph)
    assert all(torch.isfinite(v).all() for v in out.values())
    assert torch.all(taps["map"].value == 0)
    torch.testing.assert_close(taps["fusion"].value, taps["agent"].value)


def rigid(scene: Scene, angle: float, shift: tuple[float, float]) -> Scene:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, s], [-s, c]], np.float32)  # row vectors: v @ rot rotates by +angle
    moved = Scene(**{**scene.__dict__})
    moved.positions = (scene.positions @ rot + np.array(shift, np.float32)).astype(np.float32)
    moved.lane_start = (scene.lane_start @ rot + np.array(shift, np.float32)).astype(np.float32)
    moved.lane_vector = (scene.lane_vector @ rot).astype(np.float32)
    return moved


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_outputs_are_invariant_to_a_rigid_motion_of_the_world(
    input: str,
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    scene = random_scene(8)
    net = make_model(input)
    with torch.no_grad():
        out = net(build_graph(scene))
        moved = net(build_graph(rigid(scene, 2.1, (37.0, -21.0))))
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(moved[key], out[key], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_permuting_agents_permutes_the_outputs(
    input: str,
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    scene = random_scene(9, num_agents=5)
    perm = np.array([3, 0, 4, 2, 1])  # new agent j is old agent perm[j]
    shuffled = Scene(**{**scene.__dict__})
    shuffled.positions, shuffled.valid = scene.positions[perm], scene.valid[perm]
    shuffled.agent_type = scene.agent_type[perm]
    shuffled.focal = int(np.flatnonzero(perm == scene.focal)[0])
    net = make_model(input)
    with torch.no_grad():
        out, new = net(build_graph(scene)), net(build_graph(shuffled))
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(new[key], out[key][torch.from_numpy(perm)], atol=1e-5, rtol=1e-5)


def test_permuting_whole_lanes_leaves_the_teacher_unchanged(
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    scene = random_scene(10, lane_lengths=(4, 13, 2, 7))
    order = np.concatenate([np.flatnonzero(scene.lane_id == i) for i in (103, 101, 100, 102)])
    shuffled = Scene(**{**scene.__dict__})
    for name in ("lane_start", "lane_vector", "lane_id", "is_intersection"):
        setattr(shuffled, name, getattr(scene, name)[order])
    shuffled.turn_direction = scene.turn_direction[order]
    shuffled.traffic_control = scene.traffic_control[order]
    net = make_model(max_lane_segments=5)
    with torch.no_grad():
        out, new = net(build_graph(scene)), net(build_graph(shuffled))
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(new[key], out[key], atol=1e-5, rtol=1e-5)
    # the map matters to the teacher at all
    with torch.no_grad():
        fewer = net(build_graph(random_scene(10, lane_lengths=(4,))))
    assert not torch.allclose(fewer["loc"], out["loc"], atol=1e-3)


def test_mapless_student_ignores_lane_nodes(
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    data = build_graph(random_scene(11))
    net = make_model("mapless")
    assert not any("lane" in name for name, _ in net.named_parameters())
    other = build_graph(random_scene(11, lane_lengths=(9, 1)))
    with torch.no_grad():
        out = net(data)
        for variant in (mapless(data), other):
            torch.testing.assert_close(net(variant)["loc"], out["loc"], rtol=0, atol=0)


def test_parameter_counts_differ_by_the_lane_subgraph_and_the_second_branch() -> None:
    h = 64
    teacher, student = VectorNet("map", embed_dim=h), VectorNet("mapless", embed_dim=h)
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    # lane subgraph: Linear(9, H) + LN(H), then 2 x (Linear(2H, H) + LN(H))
    lane_subgraph = (9 * h + h + 2 * h) + 2 * (2 * h * h + h + 2 * h)
    second_branch = 2 * (2 * h * h + h)  # key and value projections from 2H to H
    assert count(teacher.lane_subgraph) == lane_subgraph
    assert count(teacher) - count(student) == lane_subgraph - second_branch
    print(f"VectorNet-64 teacher {count(teacher):,}, mapless student {count(student):,}")


@pytest.fixture
def one_thread():
    """Tiny tensors: one intra-op thread is faster, and robust on a loaded machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_overfits_a_tiny_batch(
    one_thread: None,
    random_scene: Callable[..., Scene],
    batch_of: Callable,
    make_model: Callable[..., VectorNet],
) -> None:
    data = batch_of([random_scene(12), random_scene(13)])
    y, valid = agent_frame_targets(data)
    scored = valid.any(1)
    net = make_model()
    net.train()
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)

    def step() -> tuple[torch.Tensor, float]:
        out = net(data)
        loss = prediction_loss(out, y, valid, "gaussian")["loss"]
        ade = (out["loc"] - y[:, None]).norm(dim=-1).mean(-1).min(-1).values[scored]
        return loss, float(ade.mean().detach())

    losses, errors = [], []
    for _ in range(300):
        loss, err = step()
        losses.append(float(loss.detach()))
        errors.append(err)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    # minADE over all modes, metres: about 4.4 at the start
    assert min(errors[-10:]) < errors[0] / 10, (errors[0], errors[-10:])
    assert np.mean(losses[-10:]) < losses[0] / 3, (losses[0], losses[-10:])


def _reframed(graph, angle: float, shift: tuple[float, float]):
    """``graph`` with its scene frame itself rotated by ``angle`` and shifted (the graph's
    tensors moved directly, bypassing build_graph's AV-centred frame)."""
    moved = graph.clone()
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, s], [-s, c]], dtype=torch.float32)  # row vectors: v @ rot
    offset = torch.tensor(shift, dtype=torch.float32)
    agent, lane = moved["agent"], moved["lane"]
    agent.pos = agent.pos @ rot + offset
    agent.x = agent.x @ rot
    agent.y = agent.y @ rot
    agent.heading = agent.heading + angle
    lane.position = lane.position @ rot + offset
    lane.vector = lane.vector @ rot
    return moved


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_focal_frame_makes_the_encoding_independent_of_the_scene_frame(
    input: str,
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    graph = build_graph(random_scene(21))
    other = _reframed(graph, 0.9, (12.0, -30.0))
    focal = make_model(input, frame="focal")
    scene = make_model(input, frame="scene")
    with torch.no_grad():
        for key, value in focal(graph).items():
            torch.testing.assert_close(focal(other)[key], value, rtol=1e-4, atol=1e-4)
        assert not torch.allclose(scene(other)["loc"], scene(graph)["loc"], atol=1e-3)


def test_unknown_frame_is_rejected() -> None:
    with pytest.raises(ValueError, match="frame must be one of"):
        VectorNet(frame="world")


def _zoomed(graph, factor: float):
    """``graph`` with every length (positions, displacements, lane vectors) times
    ``factor``."""
    moved = graph.clone()
    agent, lane = moved["agent"], moved["lane"]
    agent.pos, agent.x, agent.y = agent.pos * factor, agent.x * factor, agent.y * factor
    lane.position, lane.vector = lane.position * factor, lane.vector * factor
    return moved


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_length_scale_divides_every_coordinate_before_the_subgraphs(
    input: str,
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    graph = build_graph(random_scene(22))
    metres = make_model(input)
    decimetres = make_model(input, length_scale=10.0)
    decimetres.load_state_dict(metres.state_dict())
    zoomed = _zoomed(graph, 10.0)
    with torch.no_grad():
        feat, out = metres.encode(graph, metres.frame_of_scenes(graph))
        feat_z, out_z = decimetres.encode(zoomed, decimetres.frame_of_scenes(zoomed))
        torch.testing.assert_close(feat_z, feat, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(out_z.global_feature, out.global_feature, rtol=1e-4, atol=1e-5)
        # without the scale the same zoomed scene encodes differently: the unit matters
        feat_raw, _ = metres.encode(zoomed, metres.frame_of_scenes(zoomed))
        assert not torch.allclose(feat_raw, feat, atol=1e-3)


def test_length_scale_must_be_positive() -> None:
    with pytest.raises(ValueError, match="length_scale must be > 0"):
        VectorNet(length_scale=0.0)


def test_map_radius_ignores_far_lanes_and_reads_near_ones(
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    graph = build_graph(random_scene(24))
    focal = graph["agent"].pos[int(graph["agent"].focal_index), -1]
    lane = graph["lane"]
    distance = (lane.position + 0.5 * lane.vector - focal).norm(dim=-1)
    radius = float(distance.median())
    near = make_model(map_radius=radius)
    assert near.kept_lanes(graph).tolist() == (distance <= radius).tolist()

    def moved(which: torch.Tensor):
        other = graph.clone()
        other["lane"].turn_direction = torch.where(
            which, 2 - lane.turn_direction, lane.turn_direction
        )
        return other

    with torch.no_grad():
        reference = near(graph)["loc"]
        far_changed = near(moved(distance > radius))["loc"]
        near_changed = near(moved(distance <= radius))["loc"]
    torch.testing.assert_close(far_changed, reference)
    assert not torch.allclose(near_changed, reference, atol=1e-5)


def test_map_radius_must_be_positive() -> None:
    with pytest.raises(ValueError, match="map_radius must be > 0"):
        VectorNet(map_radius=-1.0)


def test_focal_training_reads_only_the_focal_agents_future(
    random_scene: Callable[..., Scene],
    batch_of: Callable,
    make_model: Callable[..., VectorNet],
) -> None:
    from fokd_pyg.losses import agent_frame_targets
    from fokd_pyg.training.objective import PredictionObjective

    data = batch_of([random_scene(30, name="a"), random_scene(31, name="b")])
    focal = data["agent"].focal_index.view(-1)
    y_all, valid_all = agent_frame_targets(data)
    y, valid = make_model(train_agents="focal").targets(data)
    torch.testing.assert_close(y, y_all)
    expected = torch.zeros_like(valid_all)
    expected[focal] = valid_all[focal]
    assert valid.tolist() == expected.tolist() and bool(valid[focal].any())
    assert make_model(train_agents="all").targets(data)[1].tolist() == valid_all.tolist()

    objective = PredictionObjective(make_model(train_agents="focal"))
    others = torch.ones(data["agent"].num_nodes, dtype=torch.bool)
    others[focal] = False
    with torch.no_grad():
        loss = objective(data)["loss"]
        moved = data.clone()
        moved["agent"].y = torch.where(
            others[:, None, None], data["agent"].y + 5.0, data["agent"].y
        )
        assert torch.equal(objective(moved)["loss"], loss)  # other agents: ignored
        moved["agent"].y = data["agent"].y + 5.0
        assert not torch.allclose(objective(moved)["loss"], loss)  # the focal agents count


def test_unknown_train_agents_is_rejected() -> None:
    with pytest.raises(ValueError, match="train_agents must be one of"):
        VectorNet(train_agents="av")
