"""Tests for fokd_pyg/distill/schedule.py: boundaries and spec strings."""

from __future__ import annotations

import pytest

from fokd_pyg.distill.schedule import Constant, StepDecay, parse_schedule


def test_value_switches_at_the_milestone_epoch_index() -> None:
    s = StepDecay(10.0, [10], values=[0.1])
    assert [s(e) for e in (0, 9)] == [10.0, 10.0]  # the first ten epochs (0-9)
    assert [s(e) for e in (10, 11, 1000)] == [0.1, 0.1, 0.1]


def test_factor_and_values_agree() -> None:
    by_factor = StepDecay(1.0, [10, 20, 40], factor=0.1)
    by_values = StepDecay(1.0, [10, 20, 40], values=[0.1, 0.01, 0.001])
    assert by_factor == by_values
    assert by_factor.spec() == "1,0.1@10,0.01@20,0.001@40"


def test_constant() -> None:
    c = Constant(3.5)
    assert c(0) == c(99) == 3.5
    assert c.spec() == "3.5"


@pytest.mark.parametrize(
    "spec",
    ["10", "0.25", "10,0.1@10", "1,0.1@10,0.01@20,0.001@40", "50,0.1@10"],
)
def test_spec_round_trips(spec: str) -> None:
    schedule = parse_schedule(spec)
    assert schedule.spec() == spec
    assert parse_schedule(schedule.spec()) == schedule


def test_parse_forms() -> None:
    assert parse_schedule("10@0,0.1@10") == StepDecay(10, [10], values=[0.1])
    assert parse_schedule(" 2 ") == Constant(2)
    assert parse_schedule(4) == Constant(4)
    decay = StepDecay(1.0, [10], values=[0.1])
    assert parse_schedule(decay) is decay
    assert parse_schedule(lambda epoch: 2.0 * epoch)(3) == 6.0


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("", "empty part"),
        ("10,", "empty part"),
        ("ten", "'ten' is not a number"),
        ("10,0.1", "lacks '@EPOCH'"),
        ("10@5,0.1@10", "must start at epoch 0"),
        ("10,0.1@20,0.01@10", "strictly increasing"),
        ("10,0.1@1.5", "not an integer"),
        ("10,0.1@0", "strictly increasing epochs >= 1"),
        ("-1", ">= 0"),
    ],
)
def test_bad_specs_name_the_problem(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_schedule(spec)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="exactly one of factor and values"):
        StepDecay(1.0, [10])
    with pytest.raises(ValueError, match="2 values for 1 milestones"):
        StepDecay(1.0, [10], values=[0.1, 0.01])
    with pytest.raises(ValueError, match="epoch must be a non-negative integer"):
        StepDecay(1.0, [10], factor=0.1)(-1)
    with pytest.raises(ValueError, match="epoch must be a non-negative integer"):
        Constant(1.0)(2.5)  # type: ignore[arg-type]
