"""Tests for fokd_pyg/distill/mode_matching.py: one-to-one pairing of modes."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.distill.mode_matching import match_teacher_modes


@pytest.mark.parametrize("modes", [4, 6, 8])
def test_match_teacher_modes_recovers_a_permutation(modes: int) -> None:
    gen = torch.Generator().manual_seed(modes)
    teacher = torch.randn(5, modes, 3, 2, generator=gen) * 10.0
    perm = torch.stack([torch.randperm(modes, generator=gen) for _ in range(5)])
    student = teacher.gather(1, perm[:, :, None, None].expand_as(teacher)) + 0.01
    found = match_teacher_modes(student, teacher, torch.ones(5, 3, dtype=torch.bool))
    assert torch.equal(found, perm)  # exact for K <= 6, greedy above: both find it here


def test_match_teacher_modes_minimises_the_total_not_each_mode() -> None:
    # Student modes at 0 and 1, teacher modes at 0.9 and 2 (along x and y alike): the
    # cheapest single pair is student 1 -> teacher 0 (0.1), which forces 0 -> 2 (total
    # 2.1); pairing by index costs 0.9 + 1 = 1.9, the optimum.
    student = torch.tensor([0.0, 1.0]).view(1, 2, 1, 1).expand(1, 2, 1, 2).contiguous()
    teacher = torch.tensor([0.9, 2.0]).view(1, 2, 1, 1).expand(1, 2, 1, 2).contiguous()
    found = match_teacher_modes(student, teacher, torch.ones(1, 1, dtype=torch.bool))
    assert found.tolist() == [[0, 1]]


def test_match_teacher_modes_uses_valid_steps_and_keeps_index_without_any() -> None:
    teacher = torch.zeros(2, 2, 2, 2)
    teacher[:, 1, 0] = 5.0  # mode 1 differs only at step 0
    student = teacher.flip(1).clone()
    student[:, :, 1] = 100.0  # step 1 is far off for both modes alike
    valid = torch.tensor([[True, False], [False, False]])
    found = match_teacher_modes(student, teacher, valid)
    assert found.tolist() == [[1, 0], [0, 1]]


@pytest.mark.parametrize("modes", [4, 8])  # exact and greedy
def test_match_teacher_modes_without_agents_and_bad_valid(modes: int) -> None:
    empty = torch.zeros(0, modes, 3, 2)
    found = match_teacher_modes(empty, empty, torch.zeros(0, 3, dtype=torch.bool))
    assert found.shape == (0, modes) and found.dtype == torch.long
    loc = torch.zeros(2, modes, 3, 2)
    with pytest.raises(ValueError, match="valid has shape"):
        match_teacher_modes(loc, loc, torch.ones(2, 4, dtype=torch.bool))
