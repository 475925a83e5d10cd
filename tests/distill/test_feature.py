"""Tests for fokd_pyg/distill/feature.py: the variational feature KD loss of one tap."""

from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.distill.feature import (
    FeatureDistillation,
    VarianceHead,
    gaussian_feature_nll,
    l2_feature_loss,
)
from fokd_pyg.nn.taps import TapRecord


def _fix_variance(module: FeatureDistillation, variance: float) -> None:
    """Make the variance head output ``variance`` everywhere (W = 0, matching bias)."""
    head = module.variance
    assert head is not None
    with torch.no_grad():
        head.linear.weight.zero_()
        v = variance - head.min_variance
        head.linear.bias.fill_(math.log(math.expm1(v)))


def test_nll_by_hand() -> None:
    s = torch.tensor([[0.0, 0.0]])
    t = torch.tensor([[1.0, 3.0]])
    value = gaussian_feature_nll(s, t, torch.full((1, 2), 2.0)).mean()
    # Elements 0.5 log 2 + 1/4 and 0.5 log 2 + 9/4.
    assert value.item() == pytest.approx(0.5 * math.log(2) + 1.25)
    assert l2_feature_loss(s, t).mean().item() == pytest.approx(2.5)


def test_variance_head_starts_at_init_variance_and_stays_positive() -> None:
    head = VarianceHead(4, 3, init_variance=0.5)
    x = torch.randn(6, 4) * 100
    torch.testing.assert_close(head(x), torch.full((6, 3), 0.5))
    with torch.no_grad():
        head.linear.weight.fill_(-10.0)
    assert torch.all(head(x.abs() * 1e3) > 0)


def test_gradient_pushes_student_toward_teacher() -> None:
    torch.manual_seed(0)
    kd = FeatureDistillation("agent", 4, 4)
    student = torch.randn(5, 4, requires_grad=True)
    teacher = torch.randn(5, 4)
    kd(student, teacher).backward()
    step = -student.grad
    assert torch.all(torch.sign(step) == torch.sign(teacher - student.detach()))
    # Descent on the student moves its feature onto the teacher's (the loss is a mean
    # over 20 elements at d^2 = 1, so lr 10 is a per-element step of 0.5).
    opt = torch.optim.SGD([student], lr=10.0)
    before = (student - teacher).abs().mean().item()
    for _ in range(20):
        opt.zero_grad()
        kd(student, teacher).backward()
        opt.step()
    assert (student - teacher).abs().mean().item() < 0.1 * before


def test_fixed_variance_is_scaled_l2() -> None:
    torch.manual_seed(1)
    s = torch.randn(7, 3, requires_grad=True)
    t = torch.randn(7, 3)
    var = 4.0
    kd = FeatureDistillation("fusion", 3, 3, variational=True)
    _fix_variance(kd, var)
    l2 = FeatureDistillation("fusion", 3, 3, variational=False)
    loss = kd(s, t)
    expected = 0.5 * math.log(var) + ((t - s) ** 2).mean() / (2 * var)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    (g_vid,) = torch.autograd.grad(loss, s)
    (g_l2,) = torch.autograd.grad(l2(s, t), s)
    torch.testing.assert_close(g_vid, g_l2 / var)


def test_plain_l2_equals_nll_at_unit_variance() -> None:
    s, t = torch.randn(4, 2), torch.randn(4, 2)
    vid = FeatureDistillation("agent", 2, 2, variational=True, init_variance=1.0)
    fitnets = FeatureDistillation("agent", 2, 2, variational=False)
    assert fitnets.variance is None
    assert vid(s, t).item() == pytest.approx(fitnets(s, t).item(), rel=1e-4)
    assert fitnets(s, t).item() == pytest.approx((0.5 * (t - s) ** 2).mean().item())


def test_masked_rows_contribute_nothing() -> None:
    torch.manual_seed(2)
    kd = FeatureDistillation("agent", 3, 3)
    s = torch.randn(5, 3, requires_grad=True)
    t = torch.randn(5, 3)
    s_mask = torch.tensor([True, True, False, True, True])  # e.g. padding
    t_mask = torch.tensor([True, True, True, True, False])  # e.g. no history
    loss = kd(TapRecord(s, s_mask), TapRecord(t, t_mask))
    keep = s_mask & t_mask
    reference = kd(s[keep], t[keep])
    assert loss.item() == pytest.approx(reference.item())
    (grad,) = torch.autograd.grad(loss, s)
    assert torch.all(grad[~keep] == 0) and torch.all(grad[keep] != 0)
    # Garbage in the masked rows changes nothing.
    t2 = t.clone()
    t2[~keep] = 1e6
    assert kd(TapRecord(s, s_mask), TapRecord(t2, t_mask)).item() == pytest.approx(loss.item())


def test_all_rows_masked_gives_zero() -> None:
    kd = FeatureDistillation("agent", 2, 2)
    s = torch.randn(3, 2, requires_grad=True)
    loss = kd(TapRecord(s, torch.zeros(3, dtype=torch.bool)), torch.randn(3, 2))
    assert loss.item() == 0.0
    loss.backward()


def test_no_gradient_reaches_the_teacher() -> None:
    kd = FeatureDistillation("agent", 2, 2)
    t = torch.randn(3, 2, requires_grad=True)
    kd(torch.randn(3, 2, requires_grad=True), t).backward()
    assert t.grad is None


def test_projector_maps_student_width_to_teacher_width() -> None:
    kd = FeatureDistillation("map", 3, 5, project=True)
    s = torch.randn(4, 3, requires_grad=True)
    loss = kd(s, torch.randn(4, 5))
    loss.backward()
    assert s.grad is not None and kd.projector is not None
    assert kd.variance is not None and kd.variance.linear.in_features == 3


def test_width_and_shape_errors() -> None:
    with pytest.raises(ValueError, match="tap 'map': student width 3 != teacher width 5"):
        FeatureDistillation("map", 3, 5, project=False)
    kd = FeatureDistillation("map", 3, 5, project=True)
    with pytest.raises(
        ValueError, match=r"after projection has shape \[4, 5\], teacher .*\[6, 5\]"
    ):
        kd(torch.randn(4, 3), torch.randn(6, 5))
    with pytest.raises(ValueError, match=r"student feature \[4, 2\] is not 3 wide"):
        kd(torch.randn(4, 2), torch.randn(4, 5))
    with pytest.raises(ValueError, match="mask must be bool"):
        kd(TapRecord(torch.randn(4, 3), torch.ones(3, dtype=torch.bool)), torch.randn(4, 5))


def test_half_precision_teacher_is_compared_in_the_student_dtype() -> None:
    kd = FeatureDistillation("agent", 2, 2, variational=False)
    s, t = torch.zeros(3, 2), torch.full((3, 2), 2.0)
    loss = kd(s, t.half())
    assert loss.dtype == torch.float32 and loss.item() == pytest.approx(2.0)
