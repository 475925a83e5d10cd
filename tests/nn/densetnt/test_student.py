"""Tests for the mapless DenseTNT student and the registry entry: both variants built by
name, the student's outputs and taps, and a teacher / student pair distilled."""

from __future__ import annotations

import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.distill import Distiller
from fokd_pyg.distill.goal_heatmap import GoalHeatmapDistillation
from fokd_pyg.nn.contract import Backbone, check_backbone
from fokd_pyg.nn.densetnt import DenseTNT, DenseTNTBackbone, MaplessDenseTNT
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.nn.taps import TapRecorder


def test_student_parameter_count() -> None:
    student = MaplessDenseTNT()
    assert sum(p.numel() for p in student.parameters()) == 382_073
    assert sum(p.numel() for p in student.encoder.global_graph.parameters()) == 82_560


def test_the_registry_builds_teacher_and_student() -> None:
    teacher = build_backbone("densetnt", "map")
    student = build_backbone("densetnt", "mapless")
    assert type(teacher) is DenseTNT and type(student) is MaplessDenseTNT
    assert (
        teacher.output_distribution == "goal_heatmap" and student.output_distribution == "gaussian"
    )
    for model in (teacher, student):
        assert isinstance(model, Backbone) and check_backbone(model) is model
        assert (model.historical_steps, model.future_steps, model.num_modes) == (20, 30, 6)
        assert model.paper_schedules == ("1,0.1@10", "50,0.1@10")
        assert {"default", "paper"} <= set(model.recipes)
    assert DenseTNTBackbone.paper_schedules == teacher.paper_schedules
    with pytest.raises(ValueError, match="input"):
        DenseTNTBackbone(input="road")
    with pytest.raises(ValueError, match="MaplessDenseTNT"):
        DenseTNT(input="mapless")


def test_each_variant_drops_the_other_ones_arguments() -> None:
    """A student is built from its teacher's model_kwargs (goal decoding settings
    included), a teacher from a student's; an argument of neither is still an error."""
    shared = {"hidden_dim": 32, "optimiser_steps": 7, "objective": "min_fde", "dropout": 0.1}
    teacher = build_backbone("densetnt", "map", **shared)
    student = build_backbone("densetnt", "mapless", **shared)
    assert type(teacher) is DenseTNT and type(student) is MaplessDenseTNT
    assert (teacher.hidden_dim, teacher.optimiser_steps, teacher.objective) == (32, 7, "min_fde")
    dropouts = [m.p for m in student.modules() if isinstance(m, torch.nn.Dropout)]
    assert student.hidden_dim == 32 and dropouts == [0.1]
    with pytest.raises(TypeError, match="optimizer_steps"):
        build_backbone("densetnt", "mapless", optimizer_steps=7)


def test_student_outputs_and_taps(batch: Batch) -> None:
    torch.manual_seed(0)
    student = build_backbone("densetnt", "mapless")
    with TapRecorder(student) as taps:
        out = student(batch)
    num = batch["agent"].num_nodes
    assert out["loc"].shape == out["scale"].shape == (num, 6, 30, 2)
    assert (out["scale"] > 0).all() and out["pi"].shape == (num, 6)
    assert taps["decoder_hidden"].value.shape == (num, 6, 128)
    assert taps["map"].value.shape == (num, 128)
    y, valid = student.targets(batch)
    assert valid.any(-1).nonzero().view(-1).tolist() == batch["agent"].focal_index.tolist()


def test_a_teacher_student_pair_distils(batch: Batch) -> None:
    torch.manual_seed(0)
    teacher = build_backbone("densetnt", "map", optimiser_steps=10)
    student = build_backbone("densetnt", "mapless")
    distiller = Distiller.from_example(teacher, student, batch)
    assert isinstance(distiller.output_kd, GoalHeatmapDistillation)
    assert distiller.feature_taps == ("agent", "map", "fusion")
    losses = distiller(batch, epoch=0)
    assert losses["okd"].item() > 0 and torch.isfinite(losses["loss"])
    assert losses["lambda_od"].item() == 50.0
    losses["loss"].backward()
    grads = [p.grad for p in student.parameters()]
    assert all(g is not None for g in grads) and sum(g.abs().sum() for g in grads) > 0
    assert all(p.grad is None for p in teacher.parameters())
