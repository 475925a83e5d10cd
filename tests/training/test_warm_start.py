"""Tests for fokd_pyg/warm_start.py: a network started from another's weights."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.training.warm_start import warm_start


def test_vectornet_student_takes_every_shared_tensor_and_keeps_its_own_branch() -> None:
    torch.manual_seed(0)
    teacher = build_backbone("vectornet", "map", embed_dim=16)
    student = build_backbone("vectornet", "mapless", embed_dim=16)
    own = {k: v.clone() for k, v in student.state_dict().items()}
    done = warm_start(student, teacher)

    teacher_sd, student_sd = teacher.state_dict(), student.state_dict()
    assert done.fresh == [k for k in own if k.startswith("global_graph.lin_") and "agent_map" in k]
    assert set(done.copied) | set(done.fresh) == set(own)
    assert not any(k.startswith("lane_subgraph") for k in done.copied)
    for key in done.copied:
        assert torch.equal(student_sd[key], teacher_sd[key]), key
    for key in done.fresh:
        assert torch.equal(student_sd[key], own[key]), key
    assert done.copied_numel == sum(student_sd[k].numel() for k in done.copied)
    assert done.target_numel == sum(v.numel() for v in own.values())
    # the copy is a copy: training the student leaves the teacher as it was
    before = teacher.decoder.state_dict()
    next(student.decoder.parameters()).data.add_(1.0)
    assert all(torch.equal(v, teacher.decoder.state_dict()[k]) for k, v in before.items())


def test_shapes_that_disagree_are_left_fresh() -> None:
    teacher = build_backbone("vectornet", "map", embed_dim=16)
    with pytest.raises(ValueError, match="no parameter of Sequential"):
        warm_start(torch.nn.Sequential(torch.nn.Linear(5, 7)), teacher)
    wider = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
    narrow = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 5))
    done = warm_start(wider, narrow)
    assert done.copied == ["0.weight", "0.bias"] and done.fresh == ["1.weight", "1.bias"]
    assert torch.equal(wider[0].weight, narrow[0].weight)
    assert not torch.equal(wider[1].weight[:2], narrow[1].weight[:2])
