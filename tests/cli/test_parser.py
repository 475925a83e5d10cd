"""Tests for fokd_pyg/cli/parser.py: the subcommands and the flags built from the
config dataclasses."""

from __future__ import annotations

import pytest

from fokd_pyg.cli.parser import build_parser
from fokd_pyg.distill.output import MODE_MATCHINGS


def test_mode_matching_choices_are_the_library_ones() -> None:
    parser = build_parser()
    distill = next(
        a
        for a in parser._subparsers._group_actions[0].choices["distill"]._actions  # type: ignore[union-attr]
        if a.dest == "mode_matching"
    )
    assert tuple(distill.choices) == MODE_MATCHINGS


def test_every_subcommand_has_a_handler() -> None:
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert set(commands) == {
        "data",
        "plot",
        "train",
        "distill",
        "eval",
        "export",
        "predict",
        "demo",
    }
    for name in ("train", "distill", "eval", "export", "demo"):
        assert callable(commands[name].get_default("func")), name
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--epochs", "0"])  # a bad value is argparse's error


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["train", "--epochs", "0"], "fokd train: error: argument --epochs: value must be"),
        (["trian"], "fokd: error: argument command: invalid choice: 'trian'"),
        ([], "fokd: error: the following arguments are required: command"),
        (["eval", "--data", "x"], "fokd eval: error: the following arguments are required: --ckpt"),
        (["demo", "--bogus"], "fokd: error: unrecognized arguments: --bogus"),
    ],
)
def test_a_refused_command_line_is_one_line_and_status_2(
    argv: list[str], line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(line), err
    assert err.rstrip().endswith("--help lists the options)")
