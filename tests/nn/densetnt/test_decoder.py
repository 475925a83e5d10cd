"""Tests for fokd_pyg/nn/densetnt/decoder.py: lane scoring, goal scoring and trajectory
completion for one target agent, and what the completion detaches in training."""

from __future__ import annotations

import torch

from fokd_pyg.nn.densetnt.decoder import GoalDecoder

D, T = 16, 4


def _inputs(seed: int = 0) -> tuple[GoalDecoder, torch.Tensor, torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    decoder = GoalDecoder(D, T).eval()
    return decoder, torch.randn(D), torch.randn(9, D), torch.randn(5, D)  # agent, context, lanes


def test_lane_and_goal_scores_are_log_distributions() -> None:
    decoder, agent, context, lanes = _inputs()
    lane_lp = decoder.lane_log_prob(agent, lanes, context)
    assert lane_lp.shape == (5,) and torch.logsumexp(lane_lp, 0).item() < 1e-5
    goals = torch.randn(7, 2) * 5
    goal_lp = decoder.goal_log_prob(goals, agent, context, lanes[:2])
    assert goal_lp.shape == (7,) and abs(torch.logsumexp(goal_lp, 0).item()) < 1e-5
    # the lanes chosen and the agent feature change the scores
    assert not torch.allclose(decoder.goal_log_prob(goals, agent, context, lanes[2:]), goal_lp)
    assert not torch.allclose(decoder.lane_log_prob(-agent, lanes, context), lane_lp)


def test_scores_follow_a_permutation_of_the_goals_and_lanes() -> None:
    decoder, agent, context, lanes = _inputs()
    goals = torch.randn(6, 2) * 5
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    lp = decoder.goal_log_prob(goals, agent, context, lanes)
    torch.testing.assert_close(decoder.goal_log_prob(goals[perm], agent, context, lanes), lp[perm])
    order = torch.tensor([2, 4, 0, 3, 1])
    lane_lp = decoder.lane_log_prob(agent, lanes, context)
    torch.testing.assert_close(decoder.lane_log_prob(agent, lanes[order], context), lane_lp[order])


def test_each_trajectory_is_completed_from_its_own_goal() -> None:
    decoder, agent, context, _ = _inputs()
    goals = torch.tensor([[0.0, 10.0], [3.0, 8.0], [-4.0, 6.0]])
    hidden: list[torch.Tensor] = []
    out = decoder.complete(goals, agent, context, hidden=hidden)
    assert out.shape == (3, T, 2) and hidden[0].shape == (3, D)
    torch.testing.assert_close(decoder.complete(goals[1:2], agent, context), out[1:2])
    assert not torch.allclose(out[0], out[1])


def test_training_completion_detaches_the_goal_mlp_agent_and_context() -> None:
    decoder, agent, context, _ = _inputs()
    agent.requires_grad_(True)
    context.requires_grad_(True)
    goals = torch.randn(3, 2)
    decoder.complete(goals, agent, context, detach=True).sum().backward()
    assert agent.grad is None and context.grad is None
    assert all(p.grad is None for p in decoder.goals_2D_mlps.parameters())
    assert all(p.grad is not None for p in decoder.complete_traj_decoder.parameters())
    decoder.zero_grad(set_to_none=True)
    decoder.complete(goals, agent, context).sum().backward()
    assert agent.grad is not None and context.grad is not None
    assert all(p.grad is not None for p in decoder.goals_2D_mlps.parameters())
