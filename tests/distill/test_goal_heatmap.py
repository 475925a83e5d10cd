"""Tests for fokd_pyg/distill/goal_heatmap.py: goal heat-map KD from a goal-based teacher,
hand-computed, with frames, gradients, missing goals and the Distiller's routing."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor, nn

from fokd_pyg.distill import Distiller
from fokd_pyg.distill.goal_heatmap import (
    GoalHeatmapDistillation,
    GoalKDWarning,
    cell_probability,
    check_goal_student,
    goal_heatmap_kd,
    top_goals,
)
from fokd_pyg.nn.taps import Tap

torch.set_num_threads(1)

#: The hand case: two modes, three goals with teacher probabilities 0.25, 0.15, 0.10.
HAND_LOSS = 0.753713
MU = [[0.0, 0.0], [3.0, 0.0]]
SCALE = [[1.0, 1.0], [0.5, 0.5]]
GOALS = [[0.0, 0.0], [3.0, 0.0], [1.0, 0.0]]
PROBS = [0.25, 0.15, 0.10]


def _student(mu: list[list[float]], scale: list[list[float]]) -> tuple[Tensor, Tensor]:
    """``loc``, ``scale`` ``[1, K, 2, 2]``: the given final step after one earlier step."""
    loc = torch.tensor(mu).view(1, -1, 1, 2).repeat(1, 1, 2, 1)
    loc[:, :, 0] = 0.0
    sc = torch.tensor(scale).view(1, -1, 1, 2).repeat(1, 1, 2, 1)
    return loc.requires_grad_(True), sc.requires_grad_(True)


def _hand_loss(goals: Tensor, loc: Tensor, scale: Tensor, frame: Tensor | None) -> Tensor:
    lp = torch.tensor(PROBS).log()
    loss, _ = goal_heatmap_kd(loc, scale, goals, lp, torch.zeros(3, dtype=torch.long), frame)
    return loss


def test_hand_case() -> None:
    loc, scale = _student(MU, SCALE)
    loss = _hand_loss(torch.tensor(GOALS), loc, scale, None)
    assert loss.item() == pytest.approx(HAND_LOSS, abs=1e-6)


def test_hand_case_by_the_formula() -> None:
    phi = torch.special.ndtr
    target = torch.tensor(PROBS) / sum(PROBS)
    assert target.tolist() == pytest.approx([0.5, 0.3, 0.2])
    total = 0.0
    for g, t in zip(GOALS, target.tolist()):
        best = 0.0
        for mu, s in zip(MU, SCALE):
            p = 1.0
            for d in range(2):
                hi = torch.tensor((g[d] + 0.5 - mu[d]) / s[d])
                lo = torch.tensor((g[d] - 0.5 - mu[d]) / s[d])
                p *= float(phi(hi) - phi(lo))
            best = max(best, p)
        total += -(t * math.log(best) + (1 - t) * math.log(1 - best))
    assert total / 3 == pytest.approx(HAND_LOSS, abs=1e-6)


def _rotate(v: Tensor, angle: float) -> Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.stack((v[..., 0] * c - v[..., 1] * s, v[..., 0] * s + v[..., 1] * c), -1)


@pytest.mark.parametrize("angle", [0.3, -2.1, math.pi / 2, math.pi])
def test_goals_in_a_rotated_and_translated_frame(angle: float) -> None:
    """The goal frame sits at ``origin`` rotated by ``angle`` in the agent's frame; the
    student's means are given in the agent frame: the loss is the hand case's."""
    origin = torch.tensor([4.0, -7.5])
    mu_agent = origin + _rotate(torch.tensor(MU), angle)  # isotropic scales: exact
    loc, scale = _student(mu_agent.tolist(), SCALE)
    frame = torch.tensor([[origin[0], origin[1], angle]])
    loss = _hand_loss(torch.tensor(GOALS), loc, scale, frame)
    assert loss.item() == pytest.approx(HAND_LOSS, abs=1e-5)


def test_anisotropic_scales_swap_axes_under_a_quarter_turn() -> None:
    scale_goal = [[2.0, 0.5], [0.3, 1.5]]
    loc, scale = _student(MU, scale_goal)
    direct = _hand_loss(torch.tensor(GOALS), loc, scale, None)
    origin = torch.tensor([-1.0, 2.0])
    mu_agent = origin + _rotate(torch.tensor(MU), math.pi / 2)
    swapped = [[s[1], s[0]] for s in scale_goal]
    loc2, scale2 = _student(mu_agent.tolist(), swapped)
    frame = torch.tensor([[origin[0], origin[1], math.pi / 2]])
    rotated = _hand_loss(torch.tensor(GOALS), loc2, scale2, frame)
    assert rotated.item() == pytest.approx(direct.item(), abs=1e-5)


def test_gradients_reach_only_each_goals_best_mode() -> None:
    # goal (1, 0) alone: mode 0 gives it 0.093, mode 1 0.0009, mode 2 (far) nothing
    loc, scale = _student([*MU, [50.0, 50.0]], [*SCALE, [1.0, 1.0]])
    lp = torch.tensor([0.0])
    loss, _ = goal_heatmap_kd(
        loc, scale, torch.tensor([[1.0, 0.0]]), lp, torch.zeros(1, dtype=torch.long)
    )
    loss.backward()
    assert loc.grad[0, 0, -1].abs().sum() > 0 and scale.grad[0, 0, -1].abs().sum() > 0
    assert loc.grad[0, 1:].abs().sum() == 0 and scale.grad[0, 1:].abs().sum() == 0
    assert loc.grad[0, :, 0].abs().sum() == 0  # only the last step is read


def test_gradients_of_the_hand_case_split_by_best_mode() -> None:
    loc, scale = _student([*MU, [50.0, 50.0]], [*SCALE, [1.0, 1.0]])
    _hand_loss(torch.tensor(GOALS), loc, scale, None).backward()
    # mode 1 sits on its goal's cell centre: no pull on its mean, only on its scale
    assert loc.grad[0, 0].abs().sum() > 0 and loc.grad[0, 1].abs().sum() == 0
    assert scale.grad[0, 0].abs().sum() > 0 and scale.grad[0, 1].abs().sum() > 0
    assert loc.grad[0, 2].abs().sum() == 0 and scale.grad[0, 2].abs().sum() == 0


def test_cell_probability_is_clamped() -> None:
    p = cell_probability(
        torch.tensor([[0.0, 0.0], [100.0, 0.0]]),
        torch.zeros(2, 1, 2),
        torch.full((2, 1, 2), 1e-3),
    )
    assert p.tolist() == pytest.approx([1 - 1e-6, 1e-6])


def test_laplace_cell_probability() -> None:
    mu, s = torch.tensor([[[0.3, -0.2]]]), torch.tensor([[[0.7, 1.3]]])
    g = torch.tensor([[1.0, 0.0]])
    p = cell_probability(g, mu, s, "laplace")
    cdf = torch.distributions.Laplace(mu[0, 0], s[0, 0]).cdf
    expect = (cdf(g[0] + 0.5) - cdf(g[0] - 0.5)).prod()
    assert p.item() == pytest.approx(expect.item(), rel=1e-5)


def test_top_goals_per_agent_and_renormalisation() -> None:
    lp = torch.tensor([-1.0, -3.0, -0.5, -2.0, -0.1, -4.0])
    agent = torch.tensor([0, 0, 1, 0, 1, 1])
    assert top_goals(lp, agent, 2).tolist() == [0, 3, 4, 2]
    assert top_goals(lp, agent, 10).tolist() == [0, 3, 1, 4, 2, 5]
    # N = 1 keeps each agent's best goal with target probability 1
    loc, scale = torch.zeros(2, 1, 1, 2), torch.ones(2, 1, 1, 2)
    goals = torch.zeros(6, 2)
    loss, per_agent = goal_heatmap_kd(loc, scale, goals, lp, agent, top_n=1)
    p = float(torch.special.ndtr(torch.tensor(0.5)) - torch.special.ndtr(torch.tensor(-0.5)))
    assert per_agent.tolist() == pytest.approx([-2 * math.log(p)] * 2, rel=1e-5)


def _teacher_out(goal_agent: list[int], num: int) -> dict[str, Tensor]:
    count = len(goal_agent)
    return {
        "goal": torch.tensor(GOALS[:count]) if count else torch.zeros(0, 2),
        "goal_log_prob": torch.tensor(PROBS[:count]).log(),
        "goal_agent": torch.tensor(goal_agent, dtype=torch.long),
        "goal_batch": torch.tensor(goal_agent, dtype=torch.long),
        "goal_frame": torch.zeros(num, 3),
        "target_mask": torch.ones(num, dtype=torch.bool),
    }


def test_an_agent_without_goals_gives_zero_and_a_counted_warning() -> None:
    loc, scale = _student(MU, SCALE)
    loc2, scale2 = torch.cat([loc, loc.detach()]), torch.cat([scale, scale.detach()])
    kd = GoalHeatmapDistillation()
    with pytest.warns(GoalKDWarning, match="1 target agent"):
        out = kd({"loc": loc2, "scale": scale2}, _teacher_out([0, 0, 0], 2))
    assert out["loss"].item() == pytest.approx(HAND_LOSS, abs=1e-6)
    assert kd.agents_without_goals == 1 and out["agents_without_goals"].item() == 1.0
    with pytest.warns(GoalKDWarning, match="2 target agent.*3 so far"):
        none = kd({"loc": loc2, "scale": scale2}, _teacher_out([], 2))
    assert none["loss"].item() == 0.0 and torch.isfinite(none["loss"])
    none["loss"].backward()  # connected, no NaN
    assert kd.agents_without_goals == 3 and none["agents_without_goals"].item() == 2.0
    assert torch.isfinite(loc.grad).all()


def test_a_student_without_scale_is_refused_naming_both() -> None:
    with pytest.raises(ValueError, match="teacher GoalNet.*student MeanNet.*no 'scale'"):
        check_goal_student("GoalNet", "MeanNet", {"loc": torch.zeros(1), "pi": torch.zeros(1)})
    kd = GoalHeatmapDistillation(teacher_name="GoalNet", student_name="MeanNet")
    with pytest.raises(ValueError, match="GoalNet.*MeanNet"):
        kd({"loc": torch.zeros(1, 1, 1, 2)}, _teacher_out([0], 1))


# --------------------------------------------------------------------- Distiller routing
class _GoalTeacher(nn.Module):
    """A fixed goal heat map around every agent (the hand case), one feature tap."""

    output_distribution = "goal_heatmap"
    distill_taps = ("agent",)
    decoder_hidden_tap = "decoder_hidden"
    paper_schedules = ("1,0.1@10", "50,0.1@10")

    def __init__(self) -> None:
        super().__init__()
        self.tap_agent = Tap("agent")
        self.tap_decoder_hidden = Tap("decoder_hidden")

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        n = batch["x"].shape[0]
        self.tap_agent(batch["x"])
        out = _teacher_out([0, 0, 0], n)
        out["goal_agent"] = torch.arange(n).repeat_interleave(3)
        out["goal"] = torch.tensor(GOALS).repeat(n, 1)
        out["goal_log_prob"] = torch.tensor(PROBS).log().repeat(n)
        out["goal_batch"] = out["goal_agent"]
        loc, scale = _student(MU, SCALE)
        return {
            "loc": loc.detach().repeat(n, 1, 1, 1),
            "scale": scale.detach().repeat(n, 1, 1, 1),
            "pi": torch.zeros(n, 2),
            **out,
        }


class _Student(nn.Module):
    output_distribution = "gaussian"
    decoder_hidden_tap = "decoder_hidden"

    def __init__(self, with_scale: bool = True) -> None:
        super().__init__()
        self.with_scale = with_scale
        self.lin = nn.Linear(2, 4)
        self.tap_agent = Tap("agent")
        self.tap_decoder_hidden = Tap("decoder_hidden")

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        h = self.tap_agent(self.lin(batch["x"]))
        self.tap_decoder_hidden(h.unsqueeze(1).repeat(1, 2, 1))
        loc = h[:, :2].view(-1, 1, 1, 2).repeat(1, 2, 2, 1)
        out = {"loc": loc, "pi": h[:, 2:4]}
        if self.with_scale:
            out["scale"] = (
                torch.nn.functional.softplus(h[:, :2]).view(-1, 1, 1, 2).repeat(1, 2, 2, 1) + 0.1
            )
        return out


def _batch() -> dict[str, Tensor]:
    torch.manual_seed(0)
    return {"x": torch.randn(3, 2)}


def test_the_distiller_routes_a_goal_teacher_to_the_goal_kd() -> None:
    batch = _batch()
    y, valid = torch.zeros(3, 2, 2), torch.ones(3, 2, dtype=torch.bool)
    distiller = Distiller.from_example(
        _GoalTeacher(), _Student(), batch, targets=lambda b: (y, valid), projected_taps=("agent",)
    )
    assert isinstance(distiller.output_kd, GoalHeatmapDistillation)
    assert distiller.output_kd.top_n == 100
    losses = distiller(batch, epoch=0)
    assert losses["lambda_od"].item() == 50.0 and losses["lambda_fd"].item() == 1.0
    assert distiller(batch, epoch=10)["lambda_od"].item() == pytest.approx(0.1)
    assert distiller(batch, epoch=10)["lambda_fd"].item() == pytest.approx(0.1)
    student_out = distiller.student(batch)
    expect, _ = goal_heatmap_kd(
        student_out["loc"],
        student_out["scale"],
        torch.tensor(GOALS).repeat(3, 1),
        torch.tensor(PROBS).log().repeat(3),
        torch.arange(3).repeat_interleave(3),
    )
    assert losses["okd"].item() == pytest.approx(expect.item(), rel=1e-6)
    losses["loss"].backward()
    assert distiller.student.lin.weight.grad.abs().sum() > 0


def test_the_distiller_refuses_a_student_without_scale() -> None:
    with pytest.raises(ValueError, match="_GoalTeacher.*_Student.*no 'scale'"):
        Distiller.from_example(
            _GoalTeacher(), _Student(with_scale=False), _batch(), projected_taps=("agent",)
        )


def test_the_distiller_asks_a_cache_for_the_goal_keys() -> None:
    batch = _batch()
    distiller = Distiller.from_example(_GoalTeacher(), _Student(), batch, projected_taps=("agent",))
    cached = distiller.run_teacher(batch)
    del cached["out"]["goal_frame"]
    with pytest.raises(KeyError, match="goal_frame"):
        distiller(batch, teacher_outputs=cached)
