"""Tests for fokd_pyg/training/options.py on a small dataclass: flag names, the checks of
every kind, flags parsed with the same checks, what --help shows, given values told from
defaults; and every TrainConfig flag in ``fokd train --help``."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, fields
from typing import Any

import pytest

from fokd_pyg.cli import build_parser
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.options import (
    add_flags,
    check_fields,
    check_schedule,
    cli_defaults,
    default_text_of,
    flag_name,
    given_values,
    option,
)


@dataclass
class _Opts:
    count: int = option(3, "how many", "positive_int")
    rate: float | None = option(None, "a rate", "nonneg_float")
    mode: str = option("a", "the mode", "choice", choices=("a", "b"))
    chatty: bool = option(True, "no chatter", "bool")
    strict: bool = option(False, "refuse more", "bool")
    loud: bool = option(True, "be silent", "bool", flag="--silent")
    names: list[str] = option(help="some names", kind="names", factory=lambda: ["x"])
    extra: dict[str, Any] = option(help="a JSON object", kind="json", factory=dict)
    hidden: str = option("h", "not on the command line", cli=False)
    workers: int = option(0, "workers", "nonneg_int", cli_default=2)
    lr: float = option(1.0, "a step", "positive_float", shown="the recipe")
    schedule: str = option("1,0.1@10", "a schedule", "schedule")

    def __post_init__(self) -> None:
        check_fields(self)


def _field(name: str):  # noqa: ANN202
    return next(f for f in fields(_Opts) if f.name == name)


def _parser(**kwargs: Any) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="t", exit_on_error=False)
    add_flags(parser, _Opts, **kwargs)
    return parser


def test_flag_names() -> None:
    names = {f.name: flag_name(f) for f in fields(_Opts)}
    assert names["count"] == "--count" and names["chatty"] == "--no-chatty"
    assert names["strict"] == "--strict" and names["loud"] == "--silent"
    assert names["schedule"] == "--schedule"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"count": 0}, "_Opts.count must be a positive integer, got 0"),
        ({"count": True}, "_Opts.count must be a positive integer, got True"),
        ({"workers": -1}, "_Opts.workers must be an integer >= 0, got -1"),
        ({"rate": math.nan}, "_Opts.rate must be a finite number >= 0, got nan"),
        ({"lr": 0.0}, "_Opts.lr must be a finite number > 0, got 0.0"),
        ({"mode": "c"}, "_Opts.mode must be one of \\('a', 'b'\\), got 'c'"),
        ({"chatty": 1}, "_Opts.chatty must be True or False, got 1"),
        ({"names": []}, "_Opts.names must be a non-empty list of names, got \\[\\]"),
        ({"extra": [1]}, "_Opts.extra must be a JSON object \\(dict\\), got \\[1\\]"),
        ({"hidden": ""}, "_Opts.hidden must be a non-empty string, got ''"),
        ({"schedule": "1,0.1@2.5"}, "_Opts.schedule: '2.5' in '1,0.1@2.5' is not an integer"),
    ],
)
def test_each_kind_refuses_a_bad_value_naming_the_field(kwargs: dict, message: str) -> None:
    with pytest.raises(UserError, match=f"^{message}"):
        _Opts(**kwargs)


def test_none_is_allowed_where_the_default_is_none() -> None:
    assert _Opts(rate=None).rate is None
    with pytest.raises(UserError, match="_Opts.count must be a positive integer, got None"):
        _Opts(count=None)  # type: ignore[arg-type]


def test_schedules() -> None:
    assert check_schedule(" 10,0.1@10 ", "w") == "10,0.1@10"
    with pytest.raises(UserError, match="^w must be a schedule such as '10,0.1@10', got ''"):
        check_schedule("", "w")
    with pytest.raises(UserError, match="^w: 'inf' in 'inf' is not a finite number >= 0"):
        check_schedule("inf", "w")


def test_flags_are_parsed_with_the_fields_checks_and_left_out_when_not_given() -> None:
    parser = _parser()
    args = parser.parse_args(
        ["--count", "5", "--no-chatty", "--silent", "--names", "a, b,", "--extra", '{"k": 1}']
    )
    assert given_values(_Opts, args) == {
        "count": 5,
        "chatty": False,
        "loud": False,
        "names": ["a", "b"],
        "extra": {"k": 1},
    }
    assert given_values(_Opts, parser.parse_args([])) == {}
    assert "hidden" not in {a.dest for a in parser._actions}
    for argv, why in (
        (["--count", "0"], "must be a positive integer"),
        (["--count", "two"], "expected an integer, got 'two'"),
        (["--extra", "{"], "not JSON"),
        (["--mode", "c"], "value must be one of \\('a', 'b'\\), got 'c'"),
    ):
        with pytest.raises(argparse.ArgumentError, match=why):
            parser.parse_args(argv)


def test_names_skip_and_required_choose_the_flags() -> None:
    parser = _parser(names=("count", "mode", "lr"), skip=("lr",), required=("mode",))
    actions = {a.dest: a for a in parser._actions}
    assert set(actions) == {"help", "count", "mode"}
    assert actions["mode"].required and not actions["count"].required
    assert actions["mode"].choices == ("a", "b")


def test_the_help_shows_each_default_where_it_comes_from() -> None:
    assert default_text_of(_field("count")) == "3"
    assert default_text_of(_field("workers")) == "2"  # the command line's own default
    assert default_text_of(_field("lr")) == "the recipe"
    assert default_text_of(_field("extra")) == "{}"  # JSON as typed
    assert cli_defaults(_Opts) == {"workers": 2}
    text = " ".join(_parser(default_text={"count": "the teacher's"}).format_help().split())
    assert "how many (default: the teacher's)" in text
    assert "workers (default: 2)" in text and "a step (default: the recipe)" in text


def test_every_train_config_flag_is_in_fokd_train_help() -> None:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    text = sub.choices["train"].format_help()
    for f in fields(TrainConfig):
        if f.metadata.get("cli"):
            assert flag_name(f) in text, f.name
        else:
            assert flag_name(f) not in text, f.name
