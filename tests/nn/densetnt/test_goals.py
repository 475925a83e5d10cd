"""Tests for fokd_pyg/nn/densetnt/goals.py: sparse and dense goals and the lane nucleus."""

from __future__ import annotations

import torch

from fokd_pyg.nn.densetnt.goals import dense_grid, nucleus, row_keys, sparse_goals, unique_first


def _lanes(*polylines: list[list[float]], scene: list[int] | None = None):
    width = max(len(p) for p in polylines)
    points = torch.zeros(len(polylines), width, 2)
    mask = torch.zeros(len(polylines), width, dtype=torch.bool)
    for i, p in enumerate(polylines):
        points[i, : len(p)] = torch.tensor(p)
        mask[i, : len(p)] = True
    batch = torch.tensor(scene if scene is not None else [0] * len(polylines))
    return points, mask, batch


def test_a_ten_point_lane_at_two_metres_gives_its_points_and_midpoints() -> None:
    lane = [[2.0 * i, 1.0] for i in range(10)]
    goals, scene = sparse_goals(*_lanes(lane))
    assert goals.shape == (19, 2) and scene.tolist() == [0] * 19
    assert goals[:10].tolist() == lane
    assert goals[10:].tolist() == [[2.0 * i + 1.0, 1.0] for i in range(9)]


def test_short_spacing_adds_nothing_and_shared_points_count_once() -> None:
    a = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]
    b = [[1.0, 0.0], [1.0, 3.0]]  # 3 m: two points at thirds; starts where a ends
    goals, _ = sparse_goals(*_lanes(a, b))
    expect = torch.tensor([*a, [1.0, 3.0], [1.0, 1.0], [1.0, 2.0]])
    assert torch.allclose(goals, expect)


def test_goals_are_grouped_by_scene() -> None:
    lane = [[0.0, 0.0], [2.0, 0.0]]
    goals, scene = sparse_goals(*_lanes(lane, lane, scene=[1, 0]))
    assert scene.tolist() == [0, 0, 0, 1, 1, 1]  # the same points in both scenes
    assert goals[:3].tolist() == [[0.0, 0.0], [2.0, 0.0], [1.0, 0.0]]


def test_two_goals_a_metre_apart_expand_to_thirty_grid_points() -> None:
    grid = dense_grid(torch.tensor([[0.2, -0.1], [1.1, 0.3]]))
    assert grid.shape == (30, 2)
    assert {tuple(p) for p in grid.tolist()} == {(x, y) for x in range(-2, 4) for y in range(-2, 3)}
    assert grid[0].tolist() == [-2.0, -2.0]  # the first goal's block, x-major


def test_grid_rounding_is_half_to_even() -> None:
    grid = dense_grid(torch.tensor([[0.5, 2.5]]), radius=0)
    assert grid.tolist() == [[0.0, 2.0]]
    assert dense_grid(torch.tensor([[1.5, -0.5]]), radius=0).tolist() == [[2.0, -0.0]]


def test_unique_first_keeps_the_order_of_first_occurrence() -> None:
    keys = torch.tensor([[3, 1], [0, 0], [3, 1], [2, 2], [0, 0]])
    assert unique_first(keys).tolist() == [0, 1, 3]


def _first_occurrences(rows: list[list[int]]) -> list[int]:
    seen: dict[tuple[int, ...], int] = {}
    for i, row in enumerate(rows):
        seen.setdefault(tuple(row), i)
    return sorted(seen.values())


def test_unique_first_equals_a_python_scan_of_random_rows() -> None:
    g = torch.Generator().manual_seed(0)
    for span in (3, 40, 10**6):
        keys = torch.randint(-span, span, (500, 3), generator=g)
        keys = torch.cat([keys, keys[torch.randint(0, 500, (300,), generator=g)]])
        assert unique_first(keys).tolist() == _first_occurrences(keys.tolist())


def test_row_keys_are_equal_exactly_for_equal_rows_and_refuse_overflow() -> None:
    keys = torch.tensor([[0, 5, -2], [0, 5, -2], [1, 5, -2], [0, 6, -2], [0, 5, -1]])
    flat = row_keys(keys)
    assert flat is not None
    assert flat[0] == flat[1] and len(set(flat[1:].tolist())) == 4
    wide = torch.tensor([[-(2**40), 0], [2**40, 1]])
    assert row_keys(wide) is not None  # spans 2^41 + 1 and 2: the key fits
    wide3 = torch.tensor([[-(2**40), 0, 0], [2**40, 2**30, 0], [0, 0, 0]])
    assert row_keys(wide3) is None
    assert unique_first(torch.cat([wide3, wide3])).tolist() == [0, 1, 2]


def test_nucleus_of_the_lane_scores() -> None:
    lp = torch.tensor([0.16, 0.5, 0.04, 0.3]).log()
    assert nucleus(lp).tolist() == [1, 3, 0]  # 0.5 + 0.3 + 0.16 = 0.96 > 0.95
    assert nucleus(lp, 0.99).tolist() == [1, 3, 0, 2]
