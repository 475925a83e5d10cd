"""Tests for fokd_pyg/nn/hivt/model.py: structure, invariances, mapless student, taps,
fitting, compilation."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch import Tensor
from torch_geometric.data import Batch

from fokd_pyg.graph import SceneGraph, build_graph, mapless
from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.hivt import HiVT
from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.scene import Scene

T_OBS, T_FUT = 20, 30


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize(
    ("dim", "parts"),
    [
        (64, (653_369, 365_056, 86_016, 202_752, 76_288, 250_816, 37_497)),
        (128, (2_559_993, 1_434_624, 335_872, 798_720, 300_032, 993_152, 132_217)),
    ],
)
def test_parameter_counts_match_official(dim: int, parts: tuple[int, ...]) -> None:
    model = HiVT(dim)
    local = model.local_encoder
    got = (
        _count(model),
        _count(local),
        _count(local.aa_encoder),
        _count(local.temporal_encoder),
        _count(local.al_encoder),
        _count(model.global_interactor),
        _count(model.decoder),
    )
    assert got == parts


@pytest.mark.parametrize("dim", [64, 128])
def test_student_differs_only_by_categorical_embeddings(dim: int) -> None:
    teacher, student = HiVT(dim), HiVT(dim, input="mapless")
    # 6 agent types + 19 proxy ages instead of 2 + 3 + 2 lane codes.
    assert _count(student) - _count(teacher) == (6 + (T_OBS - 1) - 7) * dim
    t_keys, s_keys = set(teacher.state_dict()), set(student.state_dict())
    prefix = "local_encoder.al_encoder."
    assert t_keys - s_keys == {
        prefix + n
        for n in ("is_intersection_embed", "turn_direction_embed", "traffic_control_embed")
    }
    assert s_keys - t_keys == {prefix + "agent_type_embed", prefix + "age_embed"}


def test_protocol_attributes_and_bad_input() -> None:
    assert HiVT.output_distribution == "laplace"
    assert HiVT(64).requires_map and not HiVT(64, input="mapless").requires_map
    with pytest.raises(ValueError, match="input"):
        HiVT(64, input="osm")


def test_official_names_and_shapes() -> None:
    sd = HiVT(64).state_dict()
    expected = {
        "local_encoder.aa_encoder.lin_q.weight": (64, 64),
        "local_encoder.aa_encoder.bos_token": (20, 64),
        "local_encoder.aa_encoder.nbr_embed.module_list.1.0.weight": (64, 2),
        "local_encoder.aa_encoder.center_embed.embed.7.bias": (64,),
        "local_encoder.temporal_encoder.transformer_encoder.layers.3.self_attn.in_proj_weight": (
            192,
            64,
        ),
        "local_encoder.temporal_encoder.transformer_encoder.norm.weight": (64,),
        "local_encoder.temporal_encoder.pos_embed": (21, 1, 64),
        "local_encoder.al_encoder.turn_direction_embed": (3, 64),
        "local_encoder.al_encoder.lane_embed.aggr_embed.2.weight": (64, 64),
        "global_interactor.rel_embed.module_list.0.3.weight": (64, 64),
        "global_interactor.global_interactor_layers.2.lin_k_edge.weight": (64, 64),
        "global_interactor.multihead_proj.weight": (384, 64),
        "decoder.loc.3.weight": (60, 64),
        "decoder.pi.6.bias": (1,),
    }
    for key, shape in expected.items():
        assert tuple(sd[key].shape) == shape, key


def _snapshot(data: SceneGraph) -> dict[tuple, Tensor]:
    return {
        (store._key, key): value.clone()
        for store in data.stores
        for key, value in store.items()
        if isinstance(value, Tensor)
    }


def test_output_shapes_scale_and_input_untouched(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graph = build_graph(make_scene(0))
    before = _snapshot(graph)
    model = make_model().train()
    out = model(graph)
    n = graph["agent"].num_nodes
    assert out["loc"].shape == (n, 6, T_FUT, 2) == out["scale"].shape
    assert out["pi"].shape == (n, 6)
    assert bool((out["scale"] > 1e-3).all())
    after = _snapshot(graph)
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_batch_equals_scenes_one_by_one(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graphs = [build_graph(make_scene(s, n=4 + s)) for s in range(3)]
    model = make_model()
    with torch.no_grad():
        batched = model(Batch.from_data_list(graphs))
        single = [model(g) for g in graphs]
    for key in ("loc", "scale", "pi"):
        assert torch.allclose(batched[key], torch.cat([o[key] for o in single]), atol=1e-5)


def _rigid(graph: SceneGraph, angle: float, shift: tuple[float, float]) -> SceneGraph:
    """The same scene, rotated by ``angle`` and shifted, in the scene frame."""
    out = graph.clone()
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, s], [-s, c]])  # row vectors: v @ rot rotates by +angle
    move = torch.tensor(shift)
    agent = out["agent"]
    agent.pos = agent.pos @ rot + move
    agent.x = agent.x @ rot
    agent.heading = agent.heading + angle
    for name in ("lane", "proxy"):
        out[name].position = out[name].position @ rot + move
        out[name].vector = out[name].vector @ rot
    return out


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_outputs_invariant_to_rigid_motion(
    input: str, make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graph = build_graph(make_scene(3))
    moved = _rigid(graph, 2.1, (37.0, -12.5))
    model = make_model(input)
    with torch.no_grad():
        a, b = model(graph), model(moved)
    for key in ("loc", "scale", "pi"):
        assert torch.allclose(a[key], b[key], atol=1e-4), key
    # The check has teeth: the rotated scene's inputs differ from the original's.
    assert not torch.allclose(graph["agent"].x, moved["agent"].x, atol=1e-2)


def _permute_agents(scene: Scene, perm: np.ndarray) -> Scene:
    inv = np.argsort(perm)
    return Scene(
        scene_id=scene.scene_id,
        positions=scene.positions[perm],
        valid=scene.valid[perm],
        agent_type=scene.agent_type[perm],
        focal=int(inv[scene.focal]),
        historical_steps=scene.historical_steps,
        av=int(inv[scene.av]) if scene.av is not None else None,
        lane_start=scene.lane_start,
        lane_vector=scene.lane_vector,
        lane_id=scene.lane_id,
        is_intersection=scene.is_intersection,
        turn_direction=scene.turn_direction,
        traffic_control=scene.traffic_control,
    )


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_outputs_equivariant_to_agent_permutation(
    input: str, make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    scene = make_scene(4)
    perm = np.array([3, 0, 5, 1, 4, 2])
    model = make_model(input)
    with torch.no_grad():
        a = model(build_graph(scene))
        b = model(build_graph(_permute_agents(scene, perm)))
    for key in ("loc", "scale", "pi"):
        assert torch.allclose(b[key], a[key][torch.from_numpy(perm)], atol=1e-5), key


def test_outputs_invariant_to_lane_permutation(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    scene = make_scene(5)
    perm = np.random.default_rng(0).permutation(scene.num_lanes)
    shuffled = make_scene(5)
    for name in ("lane_start", "lane_vector", "lane_id", "is_intersection", "turn_direction"):
        setattr(shuffled, name, getattr(scene, name)[perm])
    shuffled.traffic_control = scene.traffic_control[perm]
    model = make_model()
    g1, g2 = build_graph(scene), build_graph(shuffled)
    assert not torch.equal(g1["lane"].position, g2["lane"].position)
    with torch.no_grad():
        a, b = model(g1), model(g2)
    for key in ("loc", "scale", "pi"):
        assert torch.allclose(a[key], b[key], atol=1e-5), key


def test_teacher_reads_lanes(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    scene = make_scene(6)
    changed = make_scene(6)
    changed.turn_direction = (scene.turn_direction + 1) % 3
    model = make_model()
    with torch.no_grad():
        a, b = model(build_graph(scene)), model(build_graph(changed))
    assert not torch.allclose(a["loc"], b["loc"], atol=1e-4)


def test_student_ignores_lanes(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    scene = make_scene(7)
    other_map = make_scene(7)
    other_map.lane_start = other_map.lane_start[::-1] * 0.5
    graph = build_graph(scene)
    model = make_model("mapless")
    with torch.no_grad():
        ref = model(graph)
        for variant in (
            mapless(graph),
            build_graph(other_map),
            build_graph(scene, with_lanes=False),
        ):
            out = model(variant)
            for key in ("loc", "scale", "pi"):
                assert torch.equal(out[key], ref[key]), key


def test_teacher_on_mapless_batch_raises_naming_lanes_and_scenes(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    batch = Batch.from_data_list(
        [mapless(build_graph(make_scene(s, sid=f"id{s}"))) for s in (0, 1)]
    )
    with pytest.raises(ValueError, match=r"'lane'.*id0, id1"):
        make_model()(batch)
    with pytest.raises(ValueError, match=r"'proxy'.*scene0"):
        make_model("mapless")(build_graph(make_scene(0), with_proxies=False))


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_lone_agent_without_map_nodes_in_reach(
    input: str, make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    scene = make_scene(12, n=1)
    scene.lane_start = scene.lane_start + 1000.0  # every lane far out of the radius
    graph = build_graph(scene)
    assert graph["lane"].num_nodes == 0 and graph["proxy", "to", "agent"].edge_index.numel() == 0
    with torch.no_grad():
        out = make_model(input)(graph)
    assert out["loc"].shape == (1, 6, T_FUT, 2)
    assert all(bool(torch.isfinite(v).all()) for v in out.values())


def test_wrong_history_length_raises(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    with pytest.raises(ValueError, match=r"agent.x must be \[N, 10, 2\]"):
        make_model(historical_steps=10)(build_graph(make_scene(0)))


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_taps_shapes_masks_and_no_side_effects(
    input: str, make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graph = build_graph(make_scene(8))
    n = graph["agent"].num_nodes
    current = ~graph["agent"].padding_mask[:, T_OBS - 1]
    model = make_model(input)
    with torch.no_grad():
        plain = model(graph)
        with TapRecorder(model, detach=True) as taps:
            recorded = model(graph)
    assert set(taps) == {"agent", "map", "fusion", "global", "decoder_hidden"}
    for name in ("agent", "map", "fusion", "global"):
        assert taps[name].value.shape == (n, 64), name
    assert taps["decoder_hidden"].value.shape == (n, 6, 64)
    for record in taps.values():
        assert torch.equal(record.mask, current)
    # The agent gone at the current step has no map edge: its aggregate is zero.
    assert not current[-1] and torch.equal(taps["map"].value[-1], torch.zeros(64))
    for key in plain:
        assert torch.equal(plain[key], recorded[key])


def test_attached_taps_carry_gradients_detached_do_not(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graph = build_graph(make_scene(9))
    model = make_model().train()
    with TapRecorder(model) as taps:
        model(graph)
    taps["map"].masked().pow(2).sum().backward()
    assert model.local_encoder.al_encoder.lane_embed.aggr_embed[2].weight.grad is not None
    assert model.decoder.pi[0].weight.grad is None  # downstream of the tap
    with TapRecorder(model, detach=True) as taps:
        model(graph)
    assert all(r.value.grad_fn is None for r in taps.values())


def _wta_laplace(out: dict[str, Tensor], target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Winner-takes-all Laplace NLL + mode cross-entropy; also the best-mode ADE."""
    dist = (out["loc"] - target.unsqueeze(1)).norm(dim=-1)  # [N, K, T]
    summed = (dist * valid.unsqueeze(1)).sum(-1)
    best = summed.argmin(1)
    rows = torch.arange(target.shape[0])
    loc, scale = out["loc"][rows, best], out["scale"][rows, best]
    nll = (torch.log(2 * scale) + (target - loc).abs() / scale)[valid].mean()
    scored = valid.any(1)
    ce = torch.nn.functional.cross_entropy(out["pi"][scored], best[scored])
    ade = (summed[rows, best][scored] / valid[scored].sum(-1)).mean()
    return nll + ce, ade


def test_overfits_a_tiny_batch(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    batch = Batch.from_data_list([build_graph(make_scene(s, n=4, lanes=20)) for s in (10, 11)])
    agent = batch["agent"]
    target = to_agent_frame(agent.y, agent.heading)
    valid = ~agent.padding_mask[:, T_OBS:]
    model = make_model(dropout=0.0).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    losses, ades = [], []
    for _ in range(300):
        loss, ade = _wta_laplace(model(batch), target, valid)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        ades.append(ade.item())
    # At lr 1e-2 the late steps oscillate, and where they are depends on rounding (the
    # thread count, the order of sums): judge the best of the last 50 steps.
    assert min(ades[-50:]) < ades[0] / 20  # metres: from ~14 to well under 1
    assert min(losses[-50:]) < losses[0] - 8.0  # the NLL can turn negative: differences


def _compiled_matches_eager(
    backend: object, make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    """A ``compile_network()`` copy gives the eager outputs on scenes of other sizes
    (one compiled graph with dynamic shapes), and the eager model is unchanged."""
    import copy

    from fokd_pyg.nn.hivt.model import UNCHUNKED

    model = make_model().eval()
    state = {k: v.clone() for k, v in model.state_dict().items()}
    fast = copy.deepcopy(model).compile_network(backend=backend)
    assert all(m.edge_chunk == UNCHUNKED for m in fast.modules() if hasattr(m, "edge_chunk"))
    graphs = [
        build_graph(make_scene(seed, n=n, lanes=lanes))
        for seed, n, lanes in ((0, 6, 40), (1, 9, 70))
    ]
    graphs.append(Batch.from_data_list(graphs))
    with torch.no_grad():
        for graph in graphs:
            want, got = model(graph), fast(graph)
            for key in want:
                assert torch.allclose(got[key], want[key], atol=1e-5), key
    assert all(torch.equal(v, state[k]) for k, v in model.state_dict().items())
    # a copy does not run the original's compiled graph (its own weights count)
    twin = copy.deepcopy(fast)
    assert twin._compiled_network is None and fast._compiled_network is not None
    with torch.no_grad():
        for param in twin.parameters():
            param.mul_(0.5)
        assert not torch.allclose(twin(graphs[0])["loc"], fast(graphs[0])["loc"])


def test_compiled_network_traces_as_one_graph_and_matches_eager(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    graphs: list[object] = []

    def run_traced(gm: torch.fx.GraphModule, example_inputs: list[Tensor]) -> object:
        graphs.append(gm)  # dynamo tracing only, no code generation: fast
        return gm.forward

    _compiled_matches_eager(run_traced, make_scene, make_model)
    assert len(graphs) == 1  # no graph break, no recompilation for other sizes


@pytest.mark.slow
def test_compiled_network_with_inductor_matches_eager(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    _compiled_matches_eager("inductor", make_scene, make_model)
