"""Tests for fokd_pyg/shapes.py: the shape check shared by the losses and the metrics."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.shapes import check_modes_and_target


def test_matching_shapes_give_rows_modes_and_steps() -> None:
    modes, target = torch.zeros(4, 6, 30, 2), torch.zeros(4, 30, 2)
    assert check_modes_and_target(modes, target, ("loc", "y")) == (4, 6, 30)
    empty = torch.zeros(0, 1, 1, 2), torch.zeros(0, 1, 2)
    assert check_modes_and_target(*empty, ("a", "b")) == (0, 1, 1)


@pytest.mark.parametrize("shape", [(4, 30, 2), (4, 6, 30, 3), (1, 4, 6, 30, 2)])
def test_modes_of_another_shape_are_refused_naming_the_argument(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError) as err:
        check_modes_and_target(torch.zeros(shape), torch.zeros(4, 30, 2), ("pred", "target"))
    assert str(err.value) == f"pred must be [N, K, T, 2], got {list(shape)}"


def test_a_target_that_does_not_match_names_both_shapes() -> None:
    modes = torch.zeros(2, 3, 5, 2)
    with pytest.raises(ValueError) as err:
        check_modes_and_target(modes, torch.zeros(2, 4, 2), ("pred", "target"))
    assert str(err.value) == "target must be [2, 5, 2] to match pred [2, 3, 5, 2], got [2, 4, 2]"
    with pytest.raises(ValueError, match=r"gt must be \[2, 5, 2\]"):
        check_modes_and_target(modes, torch.zeros(3, 5, 2), ("loc", "gt"))


def test_the_name_of_the_rows_is_the_callers() -> None:
    with pytest.raises(ValueError, match=r"^pred must be \[B, K, T, 2\]"):
        check_modes_and_target(torch.zeros(3, 2), torch.zeros(3, 2), ("pred", "y"), rows="B")
