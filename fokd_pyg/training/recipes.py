"""A backbone's recipe filled into a run: the values ``fokd train`` / ``fokd distill``
use for what the command line leaves out.

Each backbone class declares ``recipes`` (:class:`~fokd_pyg.nn.contract.Recipe`):
``"default"`` (the settings measured to train at this library's scale) and ``"paper"``
(the published ones). A value is taken from, in order: the command line, the chosen
recipe, the :class:`~fokd_pyg.training.config.TrainConfig` /
``DistillOptions`` default; a distillation weight schedule left None by all three is the
backbone's ``paper_schedules`` entry. The values found are what the run saves.
"""

from __future__ import annotations

from typing import Any

from fokd_pyg.nn.contract import Recipe
from fokd_pyg.nn.registry import backbone_class
from fokd_pyg.training.errors import UserError

__all__ = ["RECIPES", "distill_values", "recipe_of", "train_values"]

#: Recipe names every backbone declares.
RECIPES = ("default", "paper")


def recipe_of(backbone: str, name: str) -> Recipe:
    """Recipe ``name`` of backbone ``backbone``."""
    recipes: dict[str, Recipe] = getattr(backbone_class(backbone), "recipes")  # noqa: B009
    if name not in recipes:
        raise UserError(f"--recipe {name!r}: backbone {backbone!r} has {', '.join(recipes)}")
    return recipes[name]


#: The ``TrainConfig`` fields a recipe may set.
TRAIN_FIELDS = ("lr", "epochs", "warmup_epochs")


def train_values(backbone: str, recipe: str, given: dict[str, Any]) -> dict[str, Any]:
    """``lr``, ``epochs`` and ``warmup_epochs`` for a run: ``given`` where present, else
    the recipe's where it sets them (absent keys keep the ``TrainConfig`` defaults)."""
    chosen = recipe_of(backbone, recipe)
    values = {k: getattr(chosen, k) for k in TRAIN_FIELDS if getattr(chosen, k) is not None}
    return {**values, **{k: v for k, v in given.items() if k in TRAIN_FIELDS}}


def distill_values(backbone: str, recipe: str, given: dict[str, Any]) -> dict[str, Any]:
    """``DistillOptions`` keyword arguments: ``given``, over the recipe's ``lambda_fd``,
    ``lambda_od`` and ``distill`` fields, with the weight schedules the backbone's
    ``paper_schedules`` where still unset."""
    chosen = recipe_of(backbone, recipe)
    values: dict[str, Any] = {
        k: getattr(chosen, k) for k in ("lambda_fd", "lambda_od") if getattr(chosen, k) is not None
    }
    values.update(chosen.distill)
    values.update(given)
    fd, od = getattr(backbone_class(backbone), "paper_schedules")  # noqa: B009
    if values.get("lambda_fd") is None:
        values["lambda_fd"] = fd
    if values.get("lambda_od") is None:
        values["lambda_od"] = od
    return values
