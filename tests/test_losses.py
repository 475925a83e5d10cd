"""Tests for fokd_pyg/losses.py: hand-computed values and HiVT's conventions."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from fokd_pyg.losses import (
    agent_frame_targets,
    gaussian_nll,
    kd_element_nll,
    laplace_nll,
    min_l2_mode,
    prediction_loss,
    soft_target_cross_entropy,
)


def _two_mode_case() -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """One agent, K = 2, T = 2; mode 0 sums L2 3, mode 1 sums L2 1."""
    y = torch.tensor([[[1.0, 0.0], [2.0, 0.0]]])
    loc = torch.tensor([[[[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [2.0, 1.0]]]])
    out = {"loc": loc, "scale": torch.ones_like(loc), "pi": torch.zeros(1, 2)}
    return out, y, torch.ones(1, 2, dtype=torch.bool)


def test_best_mode_sums_l2_over_valid_steps() -> None:
    out, y, valid = _two_mode_case()
    index, l2 = min_l2_mode(out["loc"], y, valid)
    assert index.tolist() == [1]
    assert l2.tolist() == [[3.0, 1.0]]
    # Masking the second step: mode 0 errs by 1, mode 1 by 0.
    index, l2 = min_l2_mode(out["loc"], y, torch.tensor([[True, False]]))
    assert l2.tolist() == [[1.0, 0.0]]


def test_best_mode_takes_the_first_on_ties() -> None:
    loc = torch.zeros(1, 3, 1, 2)
    index, _ = min_l2_mode(loc, torch.ones(1, 1, 2), torch.ones(1, 1, dtype=torch.bool))
    assert index.tolist() == [0]


def test_laplace_prediction_loss_by_hand() -> None:
    out, y, valid = _two_mode_case()
    loss = prediction_loss(out, y, valid, "laplace")
    # Best mode 1: residuals (0,0), (0,1); b = 1 -> log 2 + mean |r| = log 2 + 1/4.
    assert loss["reg"].item() == pytest.approx(math.log(2) + 0.25)
    # Uniform logits: CE = log 2 whatever the soft target.
    assert loss["cls"].item() == pytest.approx(math.log(2))
    assert loss["loss"].item() == pytest.approx(2 * math.log(2) + 0.25)


def test_gaussian_prediction_loss_by_hand() -> None:
    out, y, valid = _two_mode_case()
    out["scale"] = torch.full_like(out["scale"], 2.0)
    loss = prediction_loss(out, y, valid, "gaussian")
    # sigma = 2: 0.5 log(2 pi 4) + r^2 / 8, r^2 mean = 1/4.
    assert loss["reg"].item() == pytest.approx(0.5 * math.log(8 * math.pi) + 0.25 / 8)


def test_soft_target_is_softmax_of_minus_mean_l2() -> None:
    out, y, valid = _two_mode_case()
    out["pi"] = torch.tensor([[0.3, -0.7]])
    loss = prediction_loss(out, y, valid)
    # Soft target softmax(-[3, 1] / 2); CE against log_softmax(pi).
    p = torch.softmax(torch.tensor([-1.5, -0.5]), 0)
    logp = torch.log_softmax(torch.tensor([0.3, -0.7]), 0)
    assert loss["cls"].item() == pytest.approx(-(p * logp).sum().item(), rel=1e-6)


def test_masked_steps_and_agents_without_future_do_not_count() -> None:
    out, y, valid = _two_mode_case()
    base = prediction_loss(out, y, valid)
    # A second agent without any valid future step, with wild predictions.
    out2 = {
        "loc": torch.cat([out["loc"], torch.full((1, 2, 2, 2), 1e3)]),
        "scale": torch.cat([out["scale"], torch.full((1, 2, 2, 2), 1e-3)]),
        "pi": torch.cat([out["pi"], torch.tensor([[50.0, -50.0]])]),
    }
    y2 = torch.cat([y, torch.zeros(1, 2, 2)])
    valid2 = torch.cat([valid, torch.zeros(1, 2, dtype=torch.bool)])
    with_masked = prediction_loss(out2, y2, valid2)
    for key in ("reg", "cls", "loss"):
        assert with_masked[key].item() == pytest.approx(base[key].item())


def test_regression_is_pooled_over_valid_elements_not_per_agent() -> None:
    # Agent A: 1 valid step, residual 2; agent B: 3 valid steps, residual 0. K = 1, b = 1.
    loc = torch.zeros(2, 1, 3, 2)
    y = torch.zeros(2, 3, 2)
    y[0, 0, 0] = 2.0
    valid = torch.tensor([[True, False, False], [True, True, True]])
    out = {"loc": loc, "scale": torch.ones_like(loc), "pi": torch.zeros(2, 1)}
    reg = prediction_loss(out, y, valid)["reg"]
    # 8 valid elements, total |r| = 2 -> log 2 + 2 / 8 (per-agent first would give 0.5).
    assert reg.item() == pytest.approx(math.log(2) + 0.25)


def test_only_the_best_mode_gets_regression_gradient() -> None:
    out, y, valid = _two_mode_case()
    out["loc"].requires_grad_(True)
    prediction_loss(out, y, valid)["reg"].backward()
    grad = out["loc"].grad
    assert torch.all(grad[:, 0] == 0)
    # Mode 1 predicts y = 1 where the target is 0: descent (minus the gradient) lowers it.
    assert grad[0, 1, 1, 1].item() > 0


def test_scale_clamp_has_no_gradient_effect() -> None:
    scale = torch.tensor([1e-9], requires_grad=True)
    value = laplace_nll(torch.zeros(1), scale, torch.zeros(1))
    assert value.item() == pytest.approx(math.log(2e-6))
    value.backward()
    # d/db log(2b) at the clamped b = 1e-6, passed straight through the clamp.
    assert scale.grad.item() == pytest.approx(1e6)


def test_gaussian_nll_matches_torch() -> None:
    g = torch.Generator().manual_seed(0)
    loc, target = torch.randn(5, 2, generator=g), torch.randn(5, 2, generator=g)
    sigma = torch.rand(5, 2, generator=g) + 0.1
    ours = gaussian_nll(loc, sigma, target)
    ref = F.gaussian_nll_loss(loc, target, sigma.square(), full=True, reduction="none")
    torch.testing.assert_close(ours, ref)


def test_soft_target_cross_entropy_of_one_hot_is_nll() -> None:
    logits = torch.tensor([[1.0, 2.0, 0.5]])
    target = torch.tensor([[0.0, 1.0, 0.0]])
    expected = F.cross_entropy(logits, torch.tensor([1]))
    assert soft_target_cross_entropy(logits, target).item() == pytest.approx(expected.item())


def test_matches_hivt_layout_reference() -> None:
    """Against HiVT's formulation in its own [K, N, T, 4] layout, random inputs."""
    g = torch.Generator().manual_seed(1)
    n, k, t = 7, 6, 5
    loc = torch.randn(n, k, t, 2, generator=g)
    scale = torch.rand(n, k, t, 2, generator=g) + 0.05
    pi = torch.randn(n, k, generator=g)
    y = torch.randn(n, t, 2, generator=g)
    valid = torch.rand(n, t, generator=g) > 0.3
    valid[0] = False
    ours = prediction_loss({"loc": loc, "scale": scale, "pi": pi}, y, valid)

    y_hat = torch.cat([loc, scale], -1).permute(1, 0, 2, 3)  # [K, N, T, 4]
    steps = valid.sum(-1)
    cls_mask = steps > 0
    l2 = (torch.norm(y_hat[..., :2] - y, p=2, dim=-1) * valid).sum(-1)  # [K, N]
    best = l2.argmin(0)
    y_best = y_hat[best, torch.arange(n)]
    mu, b = y_best[valid][:, :2], y_best[valid][:, 2:]
    reg = (torch.log(2 * b) + (y[valid] - mu).abs() / b).mean()
    soft = F.softmax(-l2[:, cls_mask] / steps[cls_mask], dim=0).t()
    cls = (-(soft * F.log_softmax(pi[cls_mask], -1)).sum(-1)).mean()
    assert ours["reg"].item() == pytest.approx(reg.item(), rel=1e-6)
    assert ours["cls"].item() == pytest.approx(cls.item(), rel=1e-6)


def test_no_valid_step_gives_zero_connected_losses() -> None:
    loc = torch.zeros(2, 3, 4, 2, requires_grad=True)
    out = {"loc": loc, "scale": torch.ones(2, 3, 4, 2), "pi": torch.zeros(2, 3)}
    loss = prediction_loss(out, torch.zeros(2, 4, 2), torch.zeros(2, 4, dtype=torch.bool))
    assert loss["loss"].item() == 0.0
    loss["loss"].backward()
    assert torch.all(loc.grad == 0)


def test_shape_errors_name_the_tensor() -> None:
    out, y, valid = _two_mode_case()
    with pytest.raises(ValueError, match="y must be"):
        prediction_loss(out, y[:, :1], valid)
    with pytest.raises(ValueError, match="valid must be bool"):
        prediction_loss(out, y, valid.float())
    with pytest.raises(ValueError, match="unknown output distribution 'cauchy'"):
        prediction_loss(out, y, valid, "cauchy")
    with pytest.raises(ValueError, match="pi has shape"):
        prediction_loss({**out, "pi": torch.zeros(1, 3)}, y, valid)


def test_agent_frame_targets_rotate_by_minus_heading() -> None:
    agent = SimpleNamespace(
        y=torch.tensor([[[0.0, 1.0], [0.0, 2.0]], [[3.0, 0.0], [0.0, 0.0]]]),
        heading=torch.tensor([math.pi / 2, 0.0]),
        padding_mask=torch.tensor([[False, False, False, False], [False, False, False, True]]),
    )
    y, valid = agent_frame_targets({"agent": agent})
    # Agent 0 heads along +y: moving along +y is "straight ahead" (+x) in its frame.
    torch.testing.assert_close(y[0], torch.tensor([[1.0, 0.0], [2.0, 0.0]]))
    torch.testing.assert_close(y[1], agent.y[1])
    assert valid.tolist() == [[True, True], [True, False]]


def test_kd_element_nll_is_the_nll_less_its_constants() -> None:
    diff = torch.tensor([1.0, -3.0, 0.0])
    scale = torch.tensor([2.0, 0.5, 1.0])
    zero = torch.zeros(3)
    laplace = laplace_nll(zero, scale, diff) - math.log(2.0)
    gaussian = gaussian_nll(zero, scale, diff) - 0.5 * math.log(2.0 * math.pi)
    torch.testing.assert_close(kd_element_nll(diff, scale, "laplace"), laplace)
    torch.testing.assert_close(kd_element_nll(diff, scale, "gaussian"), gaussian)
    with pytest.raises(ValueError, match="unknown output distribution 'cauchy'"):
        kd_element_nll(diff, scale, "cauchy")
