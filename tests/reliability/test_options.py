"""G: one source of truth for options (the flags are the dataclass fields), and defaults
that train (the backbone's recipe), recorded in the saved config."""

from __future__ import annotations

import argparse
from dataclasses import MISSING, fields
from pathlib import Path

import pytest
import torch

from fokd_pyg.cli import build_parser
from fokd_pyg.cli.commands import train_config as _train_config
from fokd_pyg.distill.output import MODE_MATCHINGS
from fokd_pyg.distill.run import DistillOptions
from fokd_pyg.nn.registry import backbone_class
from fokd_pyg.training import TrainConfig
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.options import flag_name


def _subparser(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _actions(name: str) -> dict[str, argparse.Action]:
    return {a.dest: a for a in _subparser(name)._actions}


@pytest.mark.parametrize(
    ("command", "classes", "left_out"),
    [
        ("train", (TrainConfig,), ()),
        ("distill", (TrainConfig, DistillOptions), ("input", "init_from")),
    ],
)
def test_every_option_field_is_a_flag_with_its_choices_and_its_default_in_the_help(
    command: str, classes: tuple[type, ...], left_out: tuple[str, ...]
) -> None:
    actions = _actions(command)
    for cls in classes:
        for f in fields(cls):
            if not f.metadata.get("cli") or f.name in left_out:
                assert f.name not in actions, f.name
                continue
            action = actions[f.name]
            assert flag_name(f) in action.option_strings, f.name
            assert action.default is argparse.SUPPRESS  # given values are told apart
            if f.metadata["kind"] == "choice":
                assert tuple(action.choices) == f.metadata["choices"], f.name
            if f.metadata["kind"] != "bool" and not action.required:
                assert "(default: " in action.help, f.name
    if command == "distill":
        assert tuple(actions["mode_matching"].choices) == MODE_MATCHINGS


def test_a_mode_matching_is_validated_in_one_place() -> None:
    with pytest.raises(UserError, match=r"DistillOptions.mode_matching must be one of"):
        DistillOptions(teacher="t.pt", mode_matching="endpoint")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["distill", "--teacher", "t", "--out", "o",
                                   "--mode-matching", "endpoint"])  # fmt: skip


def test_library_checks_are_the_flags_checks() -> None:
    with pytest.raises(UserError, match=r"TrainConfig.epochs must be a positive integer, got 0"):
        TrainConfig(epochs=0)
    with pytest.raises(UserError, match=r"TrainConfig.lr must be a finite number >= 0"):
        TrainConfig(lr=float("inf"))
    with pytest.raises(UserError, match=r"DistillOptions.lambda_od: 'inf'"):
        DistillOptions(teacher="t.pt", lambda_od="1,0.1@inf")


def test_the_help_says_where_defaults_come_from() -> None:
    text = _subparser("train").format_help()
    for phrase in ("the backbone's recipe", "recipes['paper']", "(default: 32)", "--overwrite"):
        assert phrase in " ".join(text.split()), phrase


@pytest.mark.parametrize("recipe", ["default", "paper"])
def test_lr_epochs_and_warmup_come_from_the_recipe_unless_given(recipe: str) -> None:
    chosen = backbone_class("hivt-64").recipes[recipe]
    args = build_parser().parse_args(["train", "--out", "o", "--recipe", recipe])
    config = _train_config(args)
    assert (config.lr, config.epochs) == (chosen.lr, chosen.epochs)
    assert config.warmup_epochs == (chosen.warmup_epochs or 0.0)
    assert config.preprocess_workers == 2  # the command line's own default
    given = build_parser().parse_args(["train", "--out", "o", "--recipe", recipe, "--lr", "0.3"])
    assert _train_config(given).lr == 0.3 and _train_config(given).epochs == chosen.epochs
    if recipe == "default":  # not the library's defaults: the recipe decided
        defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
        assert (defaults["lr"], defaults["epochs"]) != (chosen.lr, chosen.epochs)


def test_distill_settings_come_from_the_recipe_and_are_saved(
    tmp_path: Path, data: str, fokd
) -> None:
    quick = ["--quiet", "--preprocess-workers", "0", "--batch-size", "3", "--epochs", "1",
             "--cache-dir", tmp_path / "cache", "--model-kwargs", '{"embed_dim": 8}']  # fmt: skip
    teacher = tmp_path / "t"
    assert (
        fokd("train", "--backbone", "vectornet", "--data", data, *quick, "--out", teacher).status
        == 0
    )
    cls = backbone_class("vectornet")
    for recipe in ("default", "paper"):
        out = tmp_path / recipe
        argv = ["distill", "--teacher", teacher / "last.pt", *quick, "--out", out]
        assert fokd(*argv, "--recipe", recipe, "--num-samples", "2").status == 0
        saved = torch.load(out / "last.pt")["config"]
        chosen = cls.recipes[recipe]
        assert saved["lr"] == chosen.lr and saved["epochs"] == 1  # given wins
        expected_od = chosen.lambda_od or cls.paper_schedules[1]
        assert saved["distill"]["lambda_od"] == expected_od
        assert saved["distill"]["lambda_fd"] == (chosen.lambda_fd or cls.paper_schedules[0])
        matching = chosen.distill.get("mode_matching", "index")
        assert saved["distill"]["mode_matching"] == matching
        assert saved["distill"]["num_samples"] == 2
