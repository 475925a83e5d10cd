"""Tests for fokd_pyg/distill/winner.py: winner-takes-all output KD."""

from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.distill.output import OutputDistillation, regression_kd
from fokd_pyg.distill.winner import winner_kd

LN2 = math.log(2.0)


def _points(*values: float) -> torch.Tensor:
    """One agent, one step: mode ``k`` at ``(values[k], 0)``, ``[1, K, 1, 2]``."""
    loc = torch.zeros(1, len(values), 1, 2)
    loc[0, :, 0, 0] = torch.tensor(values)
    return loc


def test_each_sample_trains_its_nearest_student_mode_by_hand() -> None:
    # Student modes at x = 0 and 10; teacher samples (one per teacher mode) at x = 9
    # and x = 1, teacher probabilities 3/4 and 1/4 (tau 1). Sample 9 pairs with student
    # mode 1 (|d| = 1), sample 1 with student mode 0 (|d| = 1); the scale is 2 and
    # Laplace: log 2 + |d| / 2 per element, the y coordinates have d = 0.
    student = _points(0.0, 10.0)
    scale = torch.full_like(student, 2.0)
    samples = _points(9.0, 1.0).unsqueeze(0)  # [1, 1, 2, 1, 2]
    teacher_pi = torch.tensor([[math.log(3.0), 0.0]])
    valid = torch.ones(1, 1, dtype=torch.bool)
    reg, cls = winner_kd(
        student, scale, torch.zeros(1, 2), samples, teacher_pi, valid, "laplace", tau=1.0
    )
    # x elements: 1/2 each, y elements: 0; weights 3/4 and 1/4 sum to one per coordinate.
    assert reg.item() == pytest.approx(LN2 + 0.25)
    # Student mode 1 wins 3/4 of the teacher's probability, mode 0 1/4; student pi uniform.
    assert cls.item() == pytest.approx(LN2)


def test_a_mode_that_wins_nothing_gets_no_regression_gradient() -> None:
    student = _points(0.0, 10.0).requires_grad_(True)
    scale = torch.full_like(student, 1.0)
    samples = _points(1.0, -1.0).unsqueeze(0)  # both nearest to student mode 0
    valid = torch.ones(1, 1, dtype=torch.bool)
    student_pi = torch.zeros(1, 2, requires_grad=True)
    reg, cls = winner_kd(student, scale, student_pi, samples, torch.zeros(1, 2), valid, "gaussian")
    (grad_loc,) = torch.autograd.grad(reg, student)
    assert grad_loc[0, 1].abs().sum().item() == 0.0
    assert grad_loc[0, 0].abs().sum().item() == 0.0  # the two samples pull 0 both ways
    (grad_pi,) = torch.autograd.grad(cls, student_pi)
    assert grad_pi[0, 0].item() < 0 < grad_pi[0, 1].item()  # mode 0 won everything


def test_winner_kd_ignores_the_order_of_the_student_modes() -> None:
    gen = torch.Generator().manual_seed(0)
    loc = torch.randn(3, 4, 5, 2, generator=gen) * 5.0
    scale = torch.rand(3, 4, 5, 2, generator=gen) + 0.5
    pi = torch.randn(3, 4, generator=gen)
    samples = torch.randn(2, 3, 4, 5, 2, generator=gen) * 5.0
    teacher_pi = torch.randn(3, 4, generator=gen)
    valid = torch.rand(3, 5, generator=gen) > 0.3
    perm = torch.tensor([2, 0, 3, 1])
    args = (samples, teacher_pi, valid, "laplace")
    reg, cls = winner_kd(loc, scale, pi, *args)
    reg_p, cls_p = winner_kd(loc[:, perm], scale[:, perm], pi[:, perm], *args)
    assert reg_p.item() == pytest.approx(reg.item(), rel=1e-6)
    assert cls_p.item() == pytest.approx(cls.item(), rel=1e-6)


def test_winner_equals_index_pairing_when_the_student_is_the_teacher() -> None:
    # Well-separated teacher modes, small noise, uniform teacher probabilities: every
    # sample's nearest student mode is its own index, so both pairings give one value.
    loc = _points(0.0, 20.0, 40.0).expand(2, 3, 1, 2).contiguous()
    scale = torch.full_like(loc, 0.7)
    samples = loc.unsqueeze(0) + 0.3 * torch.randn(4, *loc.shape, generator=torch.Generator())
    valid = torch.ones(2, 1, dtype=torch.bool)
    reg, cls = winner_kd(
        loc, scale, torch.zeros(2, 3), samples, torch.zeros(2, 3), valid, "laplace"
    )
    assert reg.item() == pytest.approx(regression_kd(loc, scale, samples, valid, "laplace").item())
    assert cls.item() == pytest.approx(math.log(3.0))


def test_agents_and_steps_without_a_future_do_not_count() -> None:
    student = _points(0.0, 10.0).expand(2, 2, 1, 2).contiguous()
    scale = torch.full_like(student, 2.0)
    samples = _points(9.0, 1.0).expand(2, 2, 1, 2).unsqueeze(0).clone()
    samples[0, 1] += 100.0  # the second agent is far off, but has no valid step
    valid = torch.tensor([[True], [False]])
    pi = torch.zeros(2, 2)
    reg, cls = winner_kd(student, scale, pi, samples, pi, valid, "laplace", tau=1.0)
    assert reg.item() == pytest.approx(LN2 + 0.25)
    assert cls.item() == pytest.approx(LN2)
    none = torch.zeros(2, 1, dtype=torch.bool)
    reg0, cls0 = winner_kd(student.requires_grad_(True), scale, pi, samples, pi, none, "laplace")
    assert reg0.item() == 0.0 and cls0.item() == 0.0 and reg0.requires_grad


def test_winner_kd_refuses_mismatched_shapes_and_bad_tau() -> None:
    loc = torch.zeros(2, 3, 4, 2)
    samples = torch.zeros(1, 2, 3, 4, 2)
    pi, valid = torch.zeros(2, 3), torch.ones(2, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="do not match"):
        winner_kd(loc, loc, pi, samples[:, :, :2], pi, valid, "laplace")
    with pytest.raises(ValueError, match="teacher pi"):
        winner_kd(loc, loc + 1, pi, samples, pi[:, :2], valid, "laplace")
    with pytest.raises(ValueError, match="valid has shape"):
        winner_kd(loc, loc + 1, pi, samples, pi, valid[:, :3], "laplace")
    with pytest.raises(ValueError, match="tau"):
        winner_kd(loc, loc + 1, pi, samples, pi, valid, "laplace", tau=0.0)


def test_output_distillation_routes_winner_and_mode_kd_off() -> None:
    # A teacher with zero scale: its samples are its means. The swapped student costs
    # nothing under winner pairing (but 10 under index pairing, tests/distill/test_output).
    t_loc = _points(0.0, 10.0)
    teacher = {"loc": t_loc, "scale": torch.zeros_like(t_loc), "pi": torch.tensor([[2.0, -1.0]])}
    swapped = {"loc": t_loc.flip(1), "pi": teacher["pi"].flip(1)}
    valid = torch.ones(1, 1, dtype=torch.bool)
    kd = OutputDistillation(hidden_dim=2, future_steps=1, mode_matching="winner")
    losses = kd(swapped, teacher, torch.zeros(1, 2, 2), valid)
    assert losses["reg"].item() == pytest.approx(0.0, abs=1e-6)  # log 1 + 0
    index = OutputDistillation(hidden_dim=2, future_steps=1)
    aligned = {"loc": t_loc.clone(), "pi": teacher["pi"].clone()}
    assert losses["cls"].item() == pytest.approx(
        index(aligned, teacher, torch.zeros(1, 2, 2), valid)["cls"].item()
    )
    off = OutputDistillation(hidden_dim=2, future_steps=1, mode_matching="winner", mode_kd=False)
    assert off(swapped, teacher, torch.zeros(1, 2, 2), valid)["cls"].item() == 0.0
