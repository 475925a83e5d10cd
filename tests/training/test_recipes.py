"""Tests for fokd_pyg/training/recipes.py on a registered stand-in backbone: a recipe by
name, and the values a run takes from the command line, the recipe and the backbone's
paper schedules, in that order."""

from __future__ import annotations

import sys
import types

import pytest

from fokd_pyg.nn.contract import Recipe
from fokd_pyg.nn.registry import BACKBONES, BackboneSpec
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.recipes import RECIPES, distill_values, recipe_of, train_values


class _Stand:
    """What the recipes read of a backbone class: ``recipes`` and ``paper_schedules``."""

    paper_schedules = ("1,0.1@10", "50,0.1@10")
    recipes = {
        "default": Recipe(lr=1e-3, warmup_epochs=0.5),
        "paper": Recipe(
            lr=2e-3, epochs=10, lambda_fd="2,0.5@5", distill={"mode_matching": "winner"}
        ),
    }


@pytest.fixture
def stand(monkeypatch: pytest.MonkeyPatch) -> str:
    """``"stand"``, registered for this test."""
    module = types.ModuleType("_stand_backbone")
    module._Stand = _Stand  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "_stand_backbone", module)
    monkeypatch.setitem(BACKBONES, "stand", BackboneSpec("_stand_backbone", "_Stand"))
    return "stand"


def test_recipes_by_name(stand: str) -> None:
    assert RECIPES == ("default", "paper")
    assert recipe_of(stand, "paper") is _Stand.recipes["paper"]
    with pytest.raises(UserError, match="^--recipe 'fast': backbone 'stand' has default, paper$"):
        recipe_of(stand, "fast")


def test_train_values_take_what_is_given_then_the_recipe(stand: str) -> None:
    # no epochs: the config's
    assert train_values(stand, "default", {}) == {"lr": 1e-3, "warmup_epochs": 0.5}
    assert train_values(stand, "paper", {}) == {"lr": 2e-3, "epochs": 10}
    given = {"epochs": 3, "batch_size": 8}  # not a recipe's business
    assert train_values(stand, "paper", given) == {"lr": 2e-3, "epochs": 3}
    given = {"warmup_epochs": 0.0}  # an explicit 0 overrides the recipe's warm-up
    assert train_values(stand, "default", given) == {"lr": 1e-3, "warmup_epochs": 0.0}


def test_distill_values_fill_the_schedules_from_the_paper(stand: str) -> None:
    assert distill_values(stand, "default", {}) == {
        "lambda_fd": "1,0.1@10",
        "lambda_od": "50,0.1@10",
    }
    assert distill_values(stand, "paper", {"tau": 0.3}) == {
        "lambda_fd": "2,0.5@5",
        "lambda_od": "50,0.1@10",
        "mode_matching": "winner",
        "tau": 0.3,
    }
    given = {"lambda_fd": "7", "mode_matching": "index"}
    assert distill_values(stand, "paper", given) == {
        "lambda_fd": "7",
        "lambda_od": "50,0.1@10",
        "mode_matching": "index",
    }
