"""Tests for fokd_pyg/nn/densetnt/goal_set.py: the K-goal set optimiser, by hand and
against brute force."""

from __future__ import annotations

import itertools

import pytest
import torch

from fokd_pyg.nn.densetnt.goal_set import (
    MISS_ERROR,
    cell_samples,
    goal_set_value,
    hit_mass,
    optimise_goal_sets,
)


def test_cell_samples_follow_the_probability_of_the_goal() -> None:
    goals = torch.tensor([[0.0, 0.0], [5.0, 0.0], [9.0, 0.0], [20.0, 0.0]])
    probs = torch.tensor([0.9, 0.008, 0.003, 0.0005])  # 9x9, 6x6, 3x3, dropped
    points, weights = cell_samples(goals, probs)
    assert points.shape[0] == 81 + 36 + 9
    assert weights.sum().item() == pytest.approx(0.911)
    assert points[:, 0].max().item() < 9.5 and points.min().item() > -0.5
    near = points[(points - goals[0]).norm(dim=-1) < 1]
    assert near.mean(0).tolist() == pytest.approx([0.0, 0.0], abs=1e-6)


def _cluster(center: tuple[float, float], mass: float) -> tuple[torch.Tensor, torch.Tensor]:
    offsets = torch.tensor([[dx, dy] for dx in (-1.0, 0.0, 1.0) for dy in (-1.0, 0.0, 1.0)])
    return torch.tensor(center) + offsets, torch.full((9,), mass / 9)


def _optimise(goals, probs, k, miss_ratio, steps=300, seed=0):
    points, weights = cell_samples(goals, probs)
    keep = probs >= 1e-3
    g = torch.Generator().manual_seed(seed)
    return optimise_goal_sets(
        points[None],
        weights[None],
        goals[keep][None],
        torch.ones(1, int(keep.sum()), dtype=torch.bool),
        k,
        miss_ratio,
        steps,
        8,
        g,
    ), (points, weights)


def test_two_clusters_ten_metres_apart_give_no_expected_miss() -> None:
    a, pa = _cluster((0.0, 0.0), 0.5)
    b, pb = _cluster((10.0, 0.0), 0.5)
    (goals, hit, value), (points, weights) = _optimise(
        torch.cat([a, b]), torch.cat([pa, pb]), 6, 1.0
    )
    assert value.item() == 0.0
    assert goal_set_value(goals, points, weights, 1.0).item() / MISS_ERROR == 0.0
    assert goals.shape == (1, 6, 2)
    assert (hit[0, :-1] >= hit[0, 1:]).all()  # sorted by hit mass
    assert hit[0, 0].item() <= 0.5 + 1e-6


def test_the_search_is_seeded() -> None:
    a, pa = _cluster((0.0, 0.0), 0.7)
    b, pb = _cluster((6.0, 4.0), 0.3)
    goals, probs = torch.cat([a, b]), torch.cat([pa, pb])
    first = _optimise(goals, probs, 3, 0.0, steps=50, seed=3)[0][0]
    again = _optimise(goals, probs, 3, 0.0, steps=50, seed=3)[0][0]
    assert torch.equal(first, again)


def test_expected_min_fde_is_within_five_percent_of_brute_force() -> None:
    goals = torch.tensor([[0.0, 0.0], [1.0, 0.0], [4.0, 3.0], [5.0, 3.0], [2.0, -4.0]])
    probs = torch.tensor([0.3, 0.2, 0.25, 0.15, 0.1])
    (found, _, value), (points, weights) = _optimise(goals, probs, 2, 0.0, steps=400)
    # brute force: every pair of a 0.5 m grid, then every pair of a 0.1 m grid around it
    grid = torch.cartesian_prod(torch.arange(-1.0, 6.01, 0.5), torch.arange(-5.0, 4.01, 0.5))
    pairs = torch.tensor(list(itertools.combinations(range(grid.shape[0]), 2)))
    values = goal_set_value(grid[pairs], points, weights, 0.0)
    coarse = grid[pairs[values.argmin()]]  # [2, 2]
    fine = torch.cartesian_prod(torch.arange(-0.5, 0.51, 0.1), torch.arange(-0.5, 0.51, 0.1))
    sets = torch.stack(
        [
            coarse[0] + fine[:, None].expand(-1, fine.shape[0], -1),
            coarse[1] + fine[None].expand(fine.shape[0], -1, -1),
        ],
        -2,
    ).reshape(-1, 2, 2)
    best = min(values.min().item(), goal_set_value(sets, points, weights, 0.0).min().item())
    assert value.item() == pytest.approx(goal_set_value(found, points, weights, 0.0).item())
    assert value.item() <= 1.05 * best


def test_six_goals_on_a_small_map_are_within_five_percent_of_brute_force() -> None:
    """K = 6 on the sparse goals of a two-lane fork (DenseTNT's own goal generation), with
    a heat map peaked at both lane ends: the expected minFDE of the search against the
    best of all 6-goal subsets of those goals."""
    from fokd_pyg.nn.densetnt.goals import sparse_goals

    straight = torch.stack([torch.zeros(6), torch.arange(0.0, 11.0, 2.0)], -1)  # (0, 0)..(0, 10)
    turn = torch.tensor([[0.0, 10.0], [2.0, 11.5], [4.0, 12.8], [6.0, 14.0]])
    points = torch.zeros(2, 6, 2)
    points[0], points[1, :4] = straight, turn
    mask = torch.tensor([[True] * 6, [True] * 4 + [False] * 2])
    goals, _ = sparse_goals(points, mask, torch.zeros(2, dtype=torch.long))
    ends = torch.tensor([[0.0, 10.0], [6.0, 14.0]])
    mix = torch.tensor([0.6, 0.4])
    density = (mix * torch.exp(-((goals[:, None] - ends) ** 2).sum(-1) / 8.0)).sum(-1)
    probs = density / density.sum()
    assert 12 <= goals.shape[0] <= 20
    (found, _, value), (cells, weights) = _optimise(goals, probs, 6, 0.0, steps=400)
    subsets = torch.tensor(list(itertools.combinations(range(goals.shape[0]), 6)))
    best = min(
        goal_set_value(goals[chunk], cells, weights, 0.0).min().item()
        for chunk in subsets.split(2048)
    )
    assert value.item() == pytest.approx(goal_set_value(found, cells, weights, 0.0).item())
    assert value.item() <= 1.05 * best


def test_hit_mass_counts_samples_within_two_metres() -> None:
    points = torch.tensor([[0.0, 0.0], [2.0, 0.0], [2.5, 0.0]])
    weights = torch.tensor([0.2, 0.3, 0.5])
    assert hit_mass(torch.tensor([[0.0, 0.0]]), points, weights).tolist() == pytest.approx([0.5])
