"""Tests for fokd_pyg/distill/output.py: output KD, hand-computed on tiny tensors."""

from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.distill.output import (
    AdjustedScaleHead,
    OutputDistillation,
    mode_kd,
    regression_kd,
    sample_teacher,
    standard_noise,
)

LN2, LN3 = math.log(2.0), math.log(3.0)


def test_samples_are_reparameterised_and_detached() -> None:
    loc = torch.tensor([[[[1.0, 2.0]]]], requires_grad=True)  # [1, 1, 1, 2]
    scale = torch.tensor([[[[0.5, 2.0]]]], requires_grad=True)
    noise = torch.tensor([[[[[1.0, -1.0]]]], [[[[0.0, 2.0]]]]])  # [2, 1, 1, 1, 2]
    x = sample_teacher(loc, scale, "laplace", num_samples=2, noise=noise)
    assert x.tolist() == [[[[[1.5, 0.0]]]], [[[[1.0, 6.0]]]]]
    assert not x.requires_grad


def test_standard_noise_moments() -> None:
    g = torch.Generator().manual_seed(0)
    like = torch.zeros(())
    lap = standard_noise((200_000,), "laplace", like, g)
    gau = standard_noise((200_000,), "gaussian", like, g)
    # Standard Laplace: E|x| = 1, Var = 2. Standard normal: Var = 1.
    assert lap.abs().mean().item() == pytest.approx(1.0, abs=0.01)
    assert lap.var().item() == pytest.approx(2.0, abs=0.05)
    assert gau.var().item() == pytest.approx(1.0, abs=0.02)
    assert torch.isfinite(lap).all()


def test_laplace_regression_kd_by_hand() -> None:
    loc = torch.zeros(1, 1, 2, 2)
    s = torch.full((1, 1, 2, 2), 2.0)
    samples = torch.tensor([[[[[1.0, 0.0], [-3.0, 2.0]]]]])  # [1, 1, 1, 2, 2]
    all_steps = torch.ones(1, 2, dtype=torch.bool)
    # log s + |x - mu| / s: |x| = 1, 0, 3, 2 -> log 2 + 6 / 8.
    value = regression_kd(loc, s, samples, all_steps, "laplace")
    assert value.item() == pytest.approx(LN2 + 0.75)
    # Only the first step is valid: |x| = 1, 0 -> log 2 + 1 / 4.
    first = torch.tensor([[True, False]])
    assert regression_kd(loc, s, samples, first, "laplace").item() == pytest.approx(LN2 + 0.25)


def test_gaussian_regression_kd_by_hand() -> None:
    loc = torch.zeros(1, 1, 2, 2)
    s = torch.full((1, 1, 2, 2), 2.0)
    samples = torch.tensor([[[[[1.0, 0.0], [-3.0, 2.0]]]]])
    valid = torch.ones(1, 2, dtype=torch.bool)
    # 0.5 log s^2 + x^2 / (2 s^2): x^2 = 1, 0, 9, 4 (mean 3.5) -> log 2 + 3.5 / 8.
    value = regression_kd(loc, s, samples, valid, "gaussian")
    assert value.item() == pytest.approx(LN2 + 3.5 / 8)


def test_mode_kd_by_hand() -> None:
    teacher = torch.tensor([[0.0, 0.5 * LN3]])  # / tau = [0, ln 3] -> p = [1/4, 3/4]
    assert mode_kd(torch.zeros(1, 2), teacher, tau=0.5).item() == pytest.approx(LN2)
    student = torch.tensor([[0.5 * LN3, 0.0]])  # log_softmax(/tau) = [ln 3/4, ln 1/4]
    expected = -(0.25 * math.log(0.75) + 0.75 * math.log(0.25))
    assert mode_kd(student, teacher, tau=0.5).item() == pytest.approx(expected)


def test_mode_kd_is_minimal_at_the_teacher_and_masks_rows() -> None:
    teacher = torch.tensor([[0.3, -1.0, 2.0], [5.0, 5.0, -5.0]])
    student = teacher.clone().requires_grad_(True)
    loss = mode_kd(student, teacher, mask=torch.tensor([True, False]))
    (grad,) = torch.autograd.grad(loss, student)
    torch.testing.assert_close(grad, torch.zeros_like(grad), atol=1e-6, rtol=0)
    p = torch.softmax(teacher[0] / 0.5, 0)
    assert loss.item() == pytest.approx(-(p * p.log()).sum().item(), rel=1e-5)


def test_adjusted_scale_head_layouts() -> None:
    torch.manual_seed(0)
    head = AdjustedScaleHead(hidden_dim=4, future_steps=3, init_scale=0.7)
    hidden = torch.randn(5, 2, 4)  # [N, K, D]
    torch.testing.assert_close(head(hidden), torch.full((5, 2, 3, 2), 0.7))
    torch.nn.init.normal_(head.linear.weight)
    torch.testing.assert_close(head(hidden.transpose(0, 1), mode_dim=0), head(hidden))
    assert torch.all(head(hidden * 100) > 0)
    per_agent = AdjustedScaleHead(hidden_dim=4, future_steps=3, num_modes=6)
    assert per_agent(torch.randn(5, 4)).shape == (5, 6, 3, 2)
    with pytest.raises(ValueError, match="expected width 4"):
        head(torch.randn(5, 2, 3))
    with pytest.raises(ValueError, match=r"must be \[N, K, D\]"):
        head(torch.randn(5, 4))


def _outputs(n: int, k: int, t: int, loc: float, scale: float, pi: torch.Tensor) -> dict:
    return {
        "loc": torch.full((n, k, t, 2), loc),
        "scale": torch.full((n, k, t, 2), scale),
        "pi": pi,
    }


def test_output_distillation_by_hand() -> None:
    # Teacher scale 0: every sample is the teacher mean (1), the student mean is 0, the
    # adjusted scale starts at 1 -> reg = log 1 + |1 - 0| / 1 = 1; uniform logits -> ln K.
    kd = OutputDistillation(hidden_dim=3, future_steps=2, num_samples=4)
    teacher = _outputs(2, 3, 2, 1.0, 0.0, torch.zeros(2, 3))
    student = _outputs(2, 3, 2, 0.0, 1.0, torch.zeros(2, 3))
    valid = torch.tensor([[True, True], [False, False]])
    losses = kd(student, teacher, torch.randn(2, 3, 3), valid)
    assert losses["reg"].item() == pytest.approx(1.0)
    assert losses["cls"].item() == pytest.approx(math.log(3))
    assert losses["loss"].item() == pytest.approx(1.0 + math.log(3))


@pytest.mark.parametrize("matching", ["index", "trajectory", "winner"])
def test_a_deterministic_teacher_is_scored_at_its_trajectories(matching: str) -> None:
    # teacher_means: the teacher's trajectories are the one sample of each mode, so its
    # scale (here wide, and absent) changes nothing; one "sample" whatever num_samples.
    torch.manual_seed(0)
    t_loc, s_loc = torch.randn(2, 3, 4, 2), torch.randn(2, 3, 4, 2)
    pi_t, pi_s = torch.randn(2, 3), torch.randn(2, 3)
    hidden, valid = torch.randn(2, 3, 5), torch.ones(2, 4, dtype=torch.bool)
    student = {"loc": s_loc, "pi": pi_s}
    ref = OutputDistillation(5, 4, teacher_distribution="gaussian",
                             student_distribution="gaussian", mode_matching=matching)  # fmt: skip
    points = OutputDistillation(5, 4, teacher_distribution="gaussian",
                                student_distribution="gaussian", num_samples=8,
                                mode_matching=matching, teacher_means=True)  # fmt: skip
    points.load_state_dict(ref.state_dict())
    exact = ref(
        student, {"loc": t_loc, "scale": torch.zeros_like(t_loc), "pi": pi_t}, hidden, valid
    )
    for teacher in (
        {"loc": t_loc, "scale": torch.full_like(t_loc, 50.0), "pi": pi_t},
        {"loc": t_loc, "pi": pi_t},
    ):
        got = points(student, teacher, hidden, valid)
        for key in ("reg", "cls", "loss"):
            assert torch.allclose(got[key], exact[key]), (matching, key)


def test_output_distillation_without_mode_kd_is_the_regression_term() -> None:
    kd = OutputDistillation(hidden_dim=3, future_steps=2, mode_kd=False)
    teacher = _outputs(2, 3, 2, 1.0, 0.0, torch.tensor([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0]]))
    pi = torch.zeros(2, 3, requires_grad=True)
    student = {"loc": torch.zeros(2, 3, 2, 2), "pi": pi}
    losses = kd(student, teacher, torch.randn(2, 3, 3), torch.ones(2, 2, dtype=torch.bool))
    assert losses["cls"].item() == 0.0
    assert losses["loss"].item() == pytest.approx(losses["reg"].item()) == pytest.approx(1.0)
    losses["loss"].backward()  # the logits get no gradient from output KD
    assert pi.grad is None or torch.count_nonzero(pi.grad) == 0


def test_mode_i_is_matched_with_mode_i() -> None:
    # Teacher modes at 0 and 10 (scale 0); the student has them in swapped order.
    t_loc = torch.zeros(1, 2, 1, 2)
    t_loc[:, 1] = 10.0
    teacher = {"loc": t_loc, "scale": torch.zeros_like(t_loc), "pi": torch.zeros(1, 2)}
    kd = OutputDistillation(hidden_dim=2, future_steps=1)
    valid = torch.ones(1, 1, dtype=torch.bool)
    same = kd({"loc": t_loc.clone(), "pi": torch.zeros(1, 2)}, teacher, torch.zeros(1, 2, 2), valid)
    swapped = {"loc": t_loc.flip(1), "pi": torch.zeros(1, 2)}
    assert same["reg"].item() == pytest.approx(0.0, abs=1e-6)  # log 1 + 0
    assert kd(swapped, teacher, torch.zeros(1, 2, 2), valid)["reg"].item() == pytest.approx(10.0)


def test_trajectory_matching_pairs_each_student_mode_with_its_nearest_teacher_mode() -> None:
    # The same scene as above: with trajectory matching the swapped order costs nothing,
    # and the teacher's mode logits follow their modes.
    t_loc = torch.zeros(1, 2, 1, 2)
    t_loc[:, 1] = 10.0
    t_pi = torch.tensor([[2.0, -1.0]])
    teacher = {"loc": t_loc, "scale": torch.zeros_like(t_loc), "pi": t_pi}
    kd = OutputDistillation(hidden_dim=2, future_steps=1, mode_matching="trajectory")
    valid = torch.ones(1, 1, dtype=torch.bool)
    swapped = {"loc": t_loc.flip(1), "pi": t_pi.flip(1)}
    losses = kd(swapped, teacher, torch.zeros(1, 2, 2), valid)
    assert losses["reg"].item() == pytest.approx(0.0, abs=1e-6)
    index = OutputDistillation(hidden_dim=2, future_steps=1)
    aligned = {"loc": t_loc.clone(), "pi": t_pi.clone()}
    expected = index(aligned, teacher, torch.zeros(1, 2, 2), valid)["cls"]
    assert losses["cls"].item() == pytest.approx(expected.item())


def test_unknown_mode_matching_is_refused() -> None:
    with pytest.raises(ValueError, match="mode_matching"):
        OutputDistillation(hidden_dim=2, future_steps=1, mode_matching="endpoint")


@pytest.mark.parametrize("distribution", ["laplace", "gaussian"])
def test_monte_carlo_matches_the_expected_nll(distribution: str) -> None:
    # mu_s = mu_t + 0.5, b_t = 0.8, s = 1 (the head's start):
    # Gaussian: E[(x - mu_s)^2] / 2 = (0.25 + 0.64) / 2; Laplace at mu_s = mu_t: E|x - mu| = b_t.
    kd = OutputDistillation(3, 4, None, distribution, distribution, num_samples=20_000)
    teacher = _outputs(1, 1, 4, 0.0, 0.8, torch.zeros(1, 1))
    offset = 0.5 if distribution == "gaussian" else 0.0
    student = _outputs(1, 1, 4, offset, 1.0, torch.zeros(1, 1))
    g = torch.Generator().manual_seed(3)
    reg = kd(student, teacher, torch.zeros(1, 1, 3), torch.ones(1, 4, dtype=torch.bool), g)["reg"]
    expected = (0.25 + 0.64) / 2 if distribution == "gaussian" else 0.8
    assert reg.item() == pytest.approx(expected, abs=0.02)


def test_gradients_reach_student_and_head_not_teacher() -> None:
    kd = OutputDistillation(hidden_dim=3, future_steps=2)
    teacher = _outputs(2, 2, 2, 1.0, 0.5, torch.randn(2, 2))
    for v in teacher.values():
        v.requires_grad_(True)
    student = _outputs(2, 2, 2, 0.0, 1.0, torch.randn(2, 2))
    student["loc"].requires_grad_(True)
    student["pi"].requires_grad_(True)
    hidden = torch.randn(2, 2, 3, requires_grad=True)
    valid = torch.tensor([[True, False], [True, True]])
    kd(student, teacher, hidden, valid)["loss"].backward()
    assert all(v.grad is None for v in teacher.values())
    assert student["loc"].grad[0, :, 1].abs().sum() == 0  # an invalid step
    assert student["loc"].grad[1].abs().sum() > 0
    assert student["pi"].grad.abs().sum() > 0
    assert kd.scale_head.linear.weight.grad.abs().sum() > 0


def test_output_distillation_errors() -> None:
    with pytest.raises(ValueError, match="not 'cauchy'"):
        OutputDistillation(3, 2, teacher_distribution="cauchy")
    kd = OutputDistillation(hidden_dim=3, future_steps=2)
    teacher = _outputs(2, 3, 2, 1.0, 1.0, torch.zeros(2, 3))
    student = _outputs(2, 2, 2, 0.0, 1.0, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="output KD needs the same agents, modes and steps"):
        kd(student, teacher, torch.randn(2, 2, 3), torch.ones(2, 2, dtype=torch.bool))


def test_half_precision_teacher_cache_is_scored_in_the_student_dtype() -> None:
    kd = OutputDistillation(hidden_dim=3, future_steps=2)
    teacher = _outputs(2, 3, 2, 1.0, 0.0, torch.zeros(2, 3))
    half = {k: v.half() for k, v in teacher.items()}
    student = _outputs(2, 3, 2, 0.0, 1.0, torch.zeros(2, 3))
    valid = torch.ones(2, 2, dtype=torch.bool)
    losses = kd(student, half, torch.randn(2, 3, 3), valid)
    assert losses["loss"].dtype == torch.float32
    assert losses["reg"].item() == pytest.approx(1.0)
