"""Tests for fokd_pyg/nn/vectornet/: polylines, subgraph, joint-softmax global graph,
the equivalent agent / map decomposition, and the teacher / mapless student models."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.losses import agent_frame_targets, prediction_loss
from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.nn.vectornet import VectorNet
from fokd_pyg.nn.vectornet.global_graph import GlobalGraph, scene_edges
from fokd_pyg.nn.vectornet.polylines import agent_polylines, lane_chunks, lane_polylines
from fokd_pyg.nn.vectornet.subgraph import PolylineSubgraph
from fokd_pyg.scene import Scene

T_OBS, T_FUT = 5, 6


def random_scene(
    seed: int, num_agents: int = 4, lane_lengths: tuple[int, ...] = (3, 12, 5), name: str = ""
) -> Scene:
    """Agents on gently curving paths near the origin; straight lanes of given lengths."""
    rng = np.random.default_rng(seed)
    t = T_OBS + T_FUT
    pos = np.zeros((num_agents, t, 2))
    for n in range(num_agents):
        start = rng.uniform(-15, 15, 2)
        heading = rng.uniform(-math.pi, math.pi)
        speed, turn = rng.uniform(0.5, 2.0), rng.uniform(-0.1, 0.1)
        angles = heading + turn * np.arange(t)
        steps = speed * np.stack([np.cos(angles), np.sin(angles)], -1)
        pos[n] = start + np.cumsum(steps, 0)
    valid = np.ones((num_agents, t), bool)
    if num_agents > 2:
        valid[2, 1] = False  # a gap in agent 2's history
    agent_type = rng.integers(0, 3, num_agents)  # drawn before the lanes: same agents
    starts, vectors, ids = [], [], []
    for lane, length in enumerate(lane_lengths):
        origin = rng.uniform(-20, 20, 2)
        angle = rng.uniform(-math.pi, math.pi)
        step = 2.0 * np.array([math.cos(angle), math.sin(angle)])
        for k in range(length):
            starts.append(origin + k * step)
            vectors.append(step)
            ids.append(100 + lane)
    num = len(ids)
    return Scene(
        scene_id=name or f"random-{seed}",
        positions=pos.astype(np.float32),
        valid=valid,
        agent_type=agent_type,
        focal=0,
        num_obs=T_OBS,
        lane_start=np.array(starts, np.float32).reshape(num, 2),
        lane_vector=np.array(vectors, np.float32).reshape(num, 2),
        lane_id=np.array(ids, np.int64),
        is_intersection=rng.random(num) < 0.3,
        turn_direction=rng.integers(0, 3, num),
        traffic_control=rng.random(num) < 0.5,
    )


def batch_of(scenes: list[Scene]):
    graphs = [build_graph(s) for s in scenes]
    return next(iter(DataLoader(graphs, batch_size=len(graphs))))


def model(map_source: str = "lane", **kwargs) -> VectorNet:
    torch.manual_seed(0)
    kwargs.setdefault("historical_steps", T_OBS)
    return VectorNet(map_source, embed_dim=32, future_steps=T_FUT, **kwargs).eval()


# --- polylines --------------------------------------------------------------------------


def test_lane_chunks_are_bounded_and_never_mix_lanes_or_scenes() -> None:
    lane_id = torch.tensor([7] * 25 + [3] * 4 + [7] * 3 + [7] * 5)
    batch = torch.tensor([0] * 32 + [1] * 5)
    got = lane_chunks(lane_id, batch, max_segments=10)
    # lane 7: chunks of 10, 10, 5; lane 3: 4; lane 7 again (a new run): 3; scene 1's lane 7: 5
    sizes = [10, 10, 5, 4, 3, 5]
    expected = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    assert torch.equal(got, expected)
    assert torch.equal(lane_chunks(lane_id, batch, 1), torch.arange(37))
    with pytest.raises(ValueError, match="max_segments"):
        lane_chunks(lane_id, batch, 0)


def test_lane_polylines_of_a_graph_respect_the_chunk_size() -> None:
    scene = random_scene(1, lane_lengths=(23, 4))
    data = build_graph(scene, prune_lanes=False)
    lanes = lane_polylines(data, max_segments=6)
    counts = torch.bincount(lanes.polyline)
    assert counts.tolist() == [6, 6, 6, 5, 4]
    for p in range(lanes.num_polylines):
        assert data["lane"].lane_id[lanes.polyline == p].unique().numel() == 1
    # vector end = start + segment vector, both in the scene frame
    torch.testing.assert_close(lanes.features[:, 2:4], data["lane"].position + data["lane"].vector)


def test_agent_polyline_vectors_follow_the_track_with_gaps() -> None:
    scene = random_scene(2)
    data = build_graph(scene)
    lines = agent_polylines(data)
    pos = data["agent"].pos
    rows = lines.polyline == 2  # agent 2 is unobserved at step 1
    feats = lines.features[rows]
    assert feats.shape[0] == T_OBS - 1
    starts, ends = feats[:, 0:2], feats[:, 2:4]
    steps = [0, 2, 3, 4]
    torch.testing.assert_close(ends, pos[2, steps])
    # no previous observation at steps 0 and 2: zero-length vectors
    torch.testing.assert_close(starts[:2], pos[2, [0, 2]])
    torch.testing.assert_close(starts[2:], pos[2, [2, 3]])
    # time feature: 0 at the current step, one-hot type
    assert feats[-1, 4].item() == 0.0 and feats[0, 4].item() == pytest.approx(-4 / T_OBS)
    assert feats[:, 5:].sum(1).eq(1).all()
    assert feats[0, 5 + int(scene.agent_type[2])].item() == 1.0


def test_bad_agent_type_names_the_field_and_scene() -> None:
    data = build_graph(random_scene(3, name="bad-type"))
    data["agent"].type = data["agent"].type + 10
    with pytest.raises(ValueError, match=r"agent\.type.*bad-type"):
        model()(data)


# --- subgraph ---------------------------------------------------------------------------


def test_subgraph_is_order_invariant_within_and_independent_across_polylines() -> None:
    torch.manual_seed(0)
    net = PolylineSubgraph(5, hidden_dim=8, num_layers=3)
    x = torch.randn(7, 5)
    polyline = torch.tensor([0, 0, 0, 1, 1, 2, 2])
    out = net(x, polyline, 3)
    assert out.shape == (3, 16)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(3))
    perm = torch.tensor([2, 0, 1, 4, 3, 6, 5])
    torch.testing.assert_close(net(x[perm], polyline[perm], 3), out)
    changed = x.clone()
    changed[5:] += 3.0  # only polyline 2
    new = net(changed, polyline, 3)
    torch.testing.assert_close(new[:2], out[:2])
    assert not torch.allclose(new[2], out[2])


# --- global graph -----------------------------------------------------------------------


def test_scene_edges_join_every_pair_of_one_scene() -> None:
    src = torch.tensor([1, 0, 1, 2])
    dst = torch.tensor([0, 1, 1])
    edges = scene_edges(src, dst)
    pairs = sorted(map(tuple, edges.t().tolist()))
    assert pairs == [(0, 1), (0, 2), (1, 0), (2, 1), (2, 2)]
    assert scene_edges(torch.zeros(0, dtype=torch.long), dst).shape == (2, 0)


def dense_reference(graph: GlobalGraph, agent, agent_batch, lanes, lane_batch):
    """The joint softmax and its split computed scene by scene with dense matrices."""
    out = []
    for b in agent_batch.unique():
        a, m = agent[agent_batch == b], lanes[lane_batch == b]
        q = graph.lin_q(a)
        keys = torch.cat([graph.lin_k(a), graph.lin_k(m)])
        values = torch.cat([graph.lin_v(a), graph.lin_v(m)])
        scale = graph.attention.score_scale
        scale = 1.0 / math.sqrt(q.shape[1]) if scale is None else scale
        w = torch.softmax(q @ keys.t() * scale, dim=1)  # [n, n + m]
        wa, wm = w[:, : a.shape[0]], w[:, a.shape[0] :]
        fa = wa @ values[: a.shape[0]] / wa.sum(1, keepdim=True)
        fm = wm @ values[a.shape[0] :] / wm.sum(1, keepdim=True).clamp_min(1e-300)
        out.append((w @ values, fa, fm, wa.sum(1), wm.sum(1)))
    return [torch.cat(parts) for parts in zip(*out)]


@pytest.mark.parametrize("score_scale", [None, 1.0])
def test_joint_softmax_decomposition_float64_with_a_scene_without_map(
    score_scale: float | None,
) -> None:
    torch.manual_seed(0)
    graph = GlobalGraph(12, 8, score_scale=score_scale).double()
    agent_batch = torch.tensor([0, 0, 0, 1, 1, 2])
    lane_batch = torch.tensor([0, 0, 0, 0, 2, 2])  # scene 1 has no map polyline
    agent, lanes = torch.randn(6, 12).double(), torch.randn(6, 12).double()
    out = graph(agent, agent_batch, lanes, lane_batch)
    # weights: one softmax per query over agent + map keys
    per_query = torch.zeros(6).double().index_add_(0, out.edge_index[1], out.weights)
    torch.testing.assert_close(per_query, torch.ones(6).double())
    torch.testing.assert_close(out.agent_weight + out.map_weight, torch.ones(6).double())
    # the identity f_global = W_a f_e_a + W_m f_e_m
    rebuilt = (
        out.agent_weight[:, None] * out.agent_feature + out.map_weight[:, None] * out.map_feature
    )
    torch.testing.assert_close(out.global_feature, rebuilt, rtol=1e-12, atol=1e-12)
    # against an independent dense computation
    ref = dense_reference(graph, agent, agent_batch, lanes, lane_batch)
    for got, want in zip(
        (out.global_feature, out.agent_feature, out.map_feature, out.agent_weight, out.map_weight),
        ref,
    ):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
    # scene 1: no map keys -> W_m = 0, f_e_m = 0, f_global = f_e_a, no NaN
    assert torch.all(out.map_weight[3:5] == 0) and torch.all(out.map_feature[3:5] == 0)
    torch.testing.assert_close(out.global_feature[3:5], out.agent_feature[3:5])
    assert torch.isfinite(out.map_feature).all()


def test_student_second_branch_splits_the_same_way() -> None:
    torch.manual_seed(1)
    graph = GlobalGraph(12, 8, second_branch=True).double()
    agent_batch = torch.tensor([0, 0, 1])
    agent = torch.randn(3, 12).double()
    out = graph(agent, agent_batch)
    assert int(out.is_map.sum()) == 3  # every agent once more, as a "map" key
    assert (out.map_weight > 0).all()
    rebuilt = (
        out.agent_weight[:, None] * out.agent_feature + out.map_weight[:, None] * out.map_feature
    )
    torch.testing.assert_close(out.global_feature, rebuilt, rtol=1e-12, atol=1e-12)
    # the map feature is a convex combination of the second-branch values
    second = graph.lin_v_agent_map(agent)
    torch.testing.assert_close(out.map_feature[2], second[2])  # alone in its scene
    with pytest.raises(ValueError, match="no map polylines"):
        graph(agent, agent_batch, agent, agent_batch)


# --- models -----------------------------------------------------------------------------


@pytest.mark.parametrize("map_source", ["lane", "proxy"])
def test_model_taps_satisfy_the_decomposition_on_random_scenes(map_source: str) -> None:
    data = batch_of([random_scene(s, num_agents=3 + s) for s in range(3)])
    net = model(map_source)
    with TapRecorder(net) as taps:
        net(data)
    _, out = net.encode(data)
    f_global, f_a, f_m = (taps[k].value for k in ("fusion", "agent", "map"))
    rebuilt = out.agent_weight[:, None] * f_a + out.map_weight[:, None] * f_m
    torch.testing.assert_close(f_global, rebuilt, rtol=1e-5, atol=1e-6)
    mask = ~data["agent"].padding_mask[:, T_OBS - 1]
    assert all(torch.equal(taps[k].mask, mask) for k in ("agent", "map", "fusion"))
    assert taps["decoder_hidden"].value.shape == (data["agent"].num_nodes, 6, 32)


def test_output_protocol_and_input_untouched() -> None:
    data = batch_of([random_scene(4), random_scene(5)])
    before = {k: v.clone() for k, v in data["agent"].items() if torch.is_tensor(v)}
    net = model()
    out = net(data)
    n = data["agent"].num_nodes
    assert out["loc"].shape == (n, 6, T_FUT, 2) and out["scale"].shape == (n, 6, T_FUT, 2)
    assert out["pi"].shape == (n, 6) and (out["scale"] > 0).all()
    assert VectorNet.output_distribution == "gaussian"
    assert net.requires_map and not model("proxy").requires_map
    for key, value in before.items():
        assert torch.equal(data["agent"][key], value), key
    with pytest.raises(ValueError, match="map_source"):
        VectorNet("map")
    with pytest.raises(ValueError, match="future steps"):
        VectorNet(future_steps=T_FUT + 1, historical_steps=T_OBS)(data)
    with pytest.raises(ValueError, match=r"historical_steps=20\) got agent.x with 5 observed"):
        VectorNet(future_steps=T_FUT)(data)


@pytest.mark.parametrize("map_source", ["lane", "proxy"])
def test_a_batch_predicts_like_its_scenes_one_by_one(map_source: str) -> None:
    scenes = [random_scene(20), random_scene(21, num_agents=3), random_scene(22, lane_lengths=())]
    net = model(map_source)
    with torch.no_grad():
        together = net(batch_of(scenes))
        alone = [net(build_graph(s)) for s in scenes]
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(
            together[key], torch.cat([o[key] for o in alone]), atol=1e-5, rtol=1e-5
        )


def test_teacher_without_lane_nodes_raises_and_without_lanes_runs() -> None:
    data = build_graph(random_scene(6, name="no-map-here"))
    with pytest.raises(ValueError, match=r"'lane'.*no-map-here"):
        model()(mapless(data))
    empty = random_scene(7, lane_lengths=())
    graph = build_graph(empty)
    assert graph["lane"].num_nodes == 0
    net = model()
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


@pytest.mark.parametrize("map_source", ["lane", "proxy"])
def test_outputs_are_invariant_to_a_rigid_motion_of_the_world(map_source: str) -> None:
    scene = random_scene(8)
    net = model(map_source)
    with torch.no_grad():
        out = net(build_graph(scene))
        moved = net(build_graph(rigid(scene, 2.1, (37.0, -21.0))))
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(moved[key], out[key], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("map_source", ["lane", "proxy"])
def test_permuting_agents_permutes_the_outputs(map_source: str) -> None:
    scene = random_scene(9, num_agents=5)
    perm = np.array([3, 0, 4, 2, 1])  # new agent j is old agent perm[j]
    shuffled = Scene(**{**scene.__dict__})
    shuffled.positions, shuffled.valid = scene.positions[perm], scene.valid[perm]
    shuffled.agent_type = scene.agent_type[perm]
    shuffled.focal = int(np.flatnonzero(perm == scene.focal)[0])
    net = model(map_source)
    with torch.no_grad():
        out, new = net(build_graph(scene)), net(build_graph(shuffled))
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(new[key], out[key][torch.from_numpy(perm)], atol=1e-5, rtol=1e-5)


def test_permuting_whole_lanes_leaves_the_teacher_unchanged() -> None:
    scene = random_scene(10, lane_lengths=(4, 13, 2, 7))
    order = np.concatenate([np.flatnonzero(scene.lane_id == i) for i in (103, 101, 100, 102)])
    shuffled = Scene(**{**scene.__dict__})
    for name in ("lane_start", "lane_vector", "lane_id", "is_intersection"):
        setattr(shuffled, name, getattr(scene, name)[order])
    shuffled.turn_direction = scene.turn_direction[order]
    shuffled.traffic_control = scene.traffic_control[order]
    net = model(max_lane_segments=5)
    with torch.no_grad():
        out, new = net(build_graph(scene)), net(build_graph(shuffled))
    for key in ("loc", "scale", "pi"):
        torch.testing.assert_close(new[key], out[key], atol=1e-5, rtol=1e-5)
    # the map matters to the teacher at all
    with torch.no_grad():
        fewer = net(build_graph(random_scene(10, lane_lengths=(4,))))
    assert not torch.allclose(fewer["loc"], out["loc"], atol=1e-3)


def test_mapless_student_ignores_lane_nodes() -> None:
    data = build_graph(random_scene(11))
    net = model("proxy")
    assert not any("lane" in name for name, _ in net.named_parameters())
    other = build_graph(random_scene(11, lane_lengths=(9, 1)))
    with torch.no_grad():
        out = net(data)
        for variant in (mapless(data), other):
            torch.testing.assert_close(net(variant)["loc"], out["loc"], rtol=0, atol=0)


def test_parameter_counts_differ_by_the_lane_subgraph_and_the_second_branch() -> None:
    h = 64
    teacher, student = VectorNet("lane", embed_dim=h), VectorNet("proxy", embed_dim=h)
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


def test_overfits_a_tiny_batch(one_thread: None) -> None:
    data = batch_of([random_scene(12), random_scene(13)])
    y, valid = agent_frame_targets(data)
    scored = valid.any(1)
    net = model()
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


@pytest.mark.parametrize("map_source", ["lane", "proxy"])
def test_focal_frame_makes_the_encoding_independent_of_the_scene_frame(map_source: str) -> None:
    graph = build_graph(random_scene(21))
    other = _reframed(graph, 0.9, (12.0, -30.0))
    focal = model(map_source, frame="focal")
    scene = model(map_source, frame="scene")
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


@pytest.mark.parametrize("map_source", ["lane", "proxy"])
def test_length_scale_divides_every_coordinate_before_the_subgraphs(map_source: str) -> None:
    graph = build_graph(random_scene(22))
    metres = model(map_source)
    decimetres = model(map_source, length_scale=10.0)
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


def test_kept_lane_segments_split_where_segments_were_dropped() -> None:
    graph = build_graph(random_scene(23, lane_lengths=(6, 4)))
    keep = torch.ones(graph["lane"].num_nodes, dtype=torch.bool)
    keep[2] = False  # inside the first lane: its kept segments form two polylines
    keep[6:] = False  # the whole second lane
    lanes = lane_polylines(graph, max_segments=10, keep=keep)
    assert lanes.polyline.tolist() == [0, 0, 1, 1, 1]
    full = lane_polylines(graph, max_segments=10)
    torch.testing.assert_close(lanes.features, full.features[keep])


def test_map_radius_ignores_far_lanes_and_reads_near_ones() -> None:
    graph = build_graph(random_scene(24))
    focal = graph["agent"].pos[int(graph["agent"].focal_index), -1]
    lane = graph["lane"]
    distance = (lane.position + 0.5 * lane.vector - focal).norm(dim=-1)
    radius = float(distance.median())
    near = model(map_radius=radius)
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


def test_focal_training_reads_only_the_focal_agents_future() -> None:
    from fokd_pyg.losses import agent_frame_targets
    from fokd_pyg.training.objective import PredictionObjective

    data = batch_of([random_scene(30, name="a"), random_scene(31, name="b")])
    focal = data["agent"].focal_index.view(-1)
    y_all, valid_all = agent_frame_targets(data)
    y, valid = model(train_agents="focal").targets(data)
    torch.testing.assert_close(y, y_all)
    expected = torch.zeros_like(valid_all)
    expected[focal] = valid_all[focal]
    assert valid.tolist() == expected.tolist() and bool(valid[focal].any())
    assert model(train_agents="all").targets(data)[1].tolist() == valid_all.tolist()

    objective = PredictionObjective(model(train_agents="focal"))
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
