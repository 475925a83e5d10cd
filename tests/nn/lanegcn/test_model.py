"""fokd_pyg/nn/lanegcn/model.py: the backbone contract, frames, batching, edge cases,
parameter counts and distillation."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.data.registry import open_source
from fokd_pyg.distill import Distiller
from fokd_pyg.distill.schedule import parse_schedule
from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.losses import agent_frame_targets, prediction_loss
from fokd_pyg.nn.contract import check_backbone
from fokd_pyg.nn.frames import from_agent_frame
from fokd_pyg.nn.lanegcn import LaneGCN, lanegcn_loss
from fokd_pyg.nn.lanegcn.lane_graph import lane_nodes
from fokd_pyg.nn.registry import backbone_class, build_backbone
from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.scene import Scene

MODULE_COUNTS = {
    "actor_net": 422_720,
    "map_net": 1_084_672,
    "a2m": 282_624,
    "m2m": 1_050_624,
    "m2a": 265_472,
    "a2a": 265_472,
    "header": 329_577,
}


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_parameter_counts_are_the_official_ones() -> None:
    teacher, student = LaneGCN("map"), LaneGCN("mapless")
    for name, count in MODULE_COUNTS.items():
        assert _count(getattr(teacher, name)) == count, name
    assert _count(teacher) == 3_701_161
    assert _count(student) == 1_017_769  # actor net + A2A + header
    assert student.map_net is None and student.a2m is None and student.m2m is None
    assert student.m2a is None


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_registry_builds_and_checks_the_contract(input: str) -> None:
    model = build_backbone("lanegcn", input)
    assert isinstance(model, LaneGCN) and model.requires_map is (input == "map")
    assert check_backbone(model) is model
    cls = backbone_class("lanegcn")
    assert cls.output_distribution == "gaussian"
    assert cls.distill_taps == ("global",) and cls.decoder_hidden_tap == "decoder_hidden"
    assert cls.paper_schedules == ("10,0.01@30", "1,0.001@30")
    fd, od = (parse_schedule(spec) for spec in cls.paper_schedules)
    assert [fd(e) for e in (0, 29, 30, 35)] == [10.0, 10.0, 0.01, 0.01]
    assert [od(e) for e in (0, 29, 30, 35)] == [1.0, 1.0, 0.001, 0.001]
    assert {"default", "paper"} <= set(cls.recipes)
    assert (model.historical_steps, model.future_steps, model.num_modes) == (20, 30, 6)


def test_outputs_and_taps(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    graph = build_graph(make_scene(0, gone_agent=True))
    n = graph["agent"].num_nodes
    for source in ("map", "mapless"):
        model = make_model(source)
        with torch.no_grad(), TapRecorder(model) as taps:
            out = model(graph)
        assert out["loc"].shape == out["scale"].shape == (n, 6, 30, 2)
        assert out["pi"].shape == (n, 6) and bool((out["scale"] > 1e-3).all())
        assert bool((out["pi"][:, :-1] >= out["pi"][:, 1:]).all())  # sorted modes
        assert taps["global"].value.shape == (n, 128) and taps["map"].value.shape == (n, 128)
        assert taps["decoder_hidden"].value.shape == (n, 6, 128)
        assert taps["global"].mask.tolist() == [True] * (n - 1) + [False]


def _moved(scene: Scene, angle: float, shift: tuple[float, float]) -> Scene:
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    return dataclasses.replace(
        scene,
        positions=scene.positions.astype(np.float64) @ rot.T + np.array(shift),
        lane_start=scene.lane_start.astype(np.float64) @ rot.T + np.array(shift),
        lane_vector=scene.lane_vector.astype(np.float64) @ rot.T,
    )


@pytest.mark.parametrize("source", ["map", "mapless"])
def test_invariant_to_a_rigid_motion_of_the_world(
    source: str, make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    scene = make_scene(3)
    scene = dataclasses.replace(scene, positions=scene.positions.astype(np.float64))
    model = make_model(source)
    with torch.no_grad():
        ref = model(build_graph(scene))
        out = model(build_graph(_moved(scene, 2.1, (350.0, -120.0))))
    for key in ("loc", "scale", "pi"):
        assert torch.allclose(out[key], ref[key], atol=1e-4), key


def test_outputs_are_the_header_offsets_in_each_agents_frame(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    graph = build_graph(make_scene(0))
    model = make_model()
    seen: list[torch.Tensor] = []
    model.header.register_forward_hook(lambda m, args, out: seen.append(out[0]))
    with torch.no_grad():
        loc = model(graph)["loc"]
    heading = graph["agent"].heading
    back = from_agent_frame(loc.flatten(1, 2), heading).view(loc.shape)
    assert torch.allclose(back, seen[0], atol=1e-5)  # scene-frame offsets from now


def test_a_batch_equals_its_scenes_one_by_one(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    far = make_scene(5, sid="far-lanes")
    far = dataclasses.replace(far, lane_start=far.lane_start + np.float32(300.0))
    scenes = [
        make_scene(1),
        make_scene(2, edges=False, sid="no-lane-edges"),
        far,
        dataclasses.replace(
            make_scene(4, sid="no-lanes"),
            lane_start=np.zeros((0, 2), np.float32),
            lane_vector=np.zeros((0, 2), np.float32),
            lane_id=np.zeros(0, np.int64),
            is_intersection=np.zeros(0, bool),
            turn_direction=np.zeros(0, np.int64),
            traffic_control=np.zeros(0, bool),
            lane_edges={},
        ),
        make_scene(6, gone_agent=True),
    ]
    graphs = [build_graph(s, prune_lanes=False) for s in scenes]
    assert graphs[3]["lane"].num_nodes == 0
    # lanes but none within the A2M / M2A radii of an agent
    lanes, agents = lane_nodes(graphs[2]).ctr, graphs[2]["agent"].pos[:, -1]
    assert lanes.shape[0] > 0 and torch.cdist(agents, lanes).min() > 100.0
    assert graphs[1]["lane", "successor", "lane"].edge_index.shape[1] == 0
    batch = next(iter(DataLoader(graphs, batch_size=len(graphs))))
    for source in ("map", "mapless"):
        model = make_model(source)
        with torch.no_grad():
            together = model(batch)
            alone = [model(g) for g in graphs]
        for key in ("loc", "scale", "pi"):
            ref = torch.cat([a[key] for a in alone])
            assert torch.allclose(together[key], ref, atol=1e-5), (source, key)


def test_an_agent_gone_now_changes_no_one_else(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    scene = make_scene(7, gone_agent=True)
    fewer = dataclasses.replace(
        scene,
        positions=scene.positions[:-1],
        valid=scene.valid[:-1],
        agent_type=scene.agent_type[:-1],
    )
    model = make_model()
    with torch.no_grad():
        out = model(build_graph(scene))
        ref = model(build_graph(fewer))
    assert torch.allclose(out["loc"][:-1], ref["loc"], atol=1e-5)


def test_map_inputs_and_errors(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    graph = build_graph(make_scene(0))
    teacher, student = make_model("map"), make_model("mapless")
    with pytest.raises(ValueError, match="needs 'lane' nodes.*lanes0"):
        teacher(mapless(graph))
    with torch.no_grad():
        assert torch.equal(student(graph)["loc"], student(mapless(graph))["loc"])
    with pytest.raises(ValueError, match="historical_steps=10"):
        make_model(historical_steps=10)(graph)
    with pytest.raises(ValueError, match="input"):
        LaneGCN("raster")
    graph["lane", "successor", "lane"].edge_index = torch.tensor([[0], [10_000]])
    with pytest.raises(ValueError, match="'lanes0'.*'successor'"):
        teacher(graph)


def test_without_lateral_edges_the_teacher_ignores_left_and_right(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    graph = build_graph(make_scene(0))
    assert graph["lane", "left", "lane"].edge_index.shape[1] > 0
    unlinked = graph.clone()
    for rel in ("left", "right"):
        unlinked["lane", rel, "lane"].edge_index = torch.zeros((2, 0), dtype=torch.long)
    full, blind = make_model("map"), make_model("map", lateral_edges=False)
    assert _count(full) == _count(blind)  # the same parameters, the same seed
    with torch.no_grad():
        assert torch.equal(blind(graph)["loc"], full(unlinked)["loc"])
        assert not torch.allclose(full(graph)["loc"], blind(graph)["loc"])


def test_training_steps_reach_every_parameter(
    make_scene: Callable[..., Scene], make_model: Callable[..., LaneGCN]
) -> None:
    graph = build_graph(make_scene(0))
    y, valid = agent_frame_targets(graph)
    model = make_model().train()
    out = model(graph)
    loss = prediction_loss(out, y, valid, "gaussian")["loss"]
    loss = loss + lanegcn_loss(out["loc"], out["pi"], y, valid)["loss"]
    loss.backward()
    unused = [n for n, p in model.named_parameters() if p.grad is None]
    assert unused == []


def test_distiller_from_example_runs_a_loss_and_backward() -> None:
    source = open_source("synthetic:scenes=2")
    graphs = [build_graph(source[i]) for i in range(2)]
    batch = next(iter(DataLoader(graphs, batch_size=2)))
    torch.manual_seed(0)
    teacher, student = build_backbone("lanegcn", "map"), build_backbone("lanegcn", "mapless")
    distiller = Distiller.from_example(teacher, student, batch)
    distiller.train()
    losses = distiller(batch)
    for key in ("loss", "pred", "fkd/global", "okd/reg", "okd/cls"):
        assert losses[key].isfinite(), key
    losses["loss"].backward()
    assert all(p.grad is not None for p in student.parameters())
    assert all(p.grad is None for p in teacher.parameters())
