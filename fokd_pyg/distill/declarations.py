"""Reading a model's backbone contract (:mod:`fokd_pyg.nn.contract`) for distillation:
a missing declaration or tap is an error naming the model and its role."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from torch import nn

from fokd_pyg.nn.taps import find_taps

__all__ = ["declared", "distribution", "require_taps"]


def declared(model: nn.Module, field: str, role: str) -> Any:
    """The contract field ``field`` of ``model`` (:mod:`fokd_pyg.nn.contract`); ``role``
    (teacher / student) names the model in the error when it declares none."""
    value = getattr(model, field, None)
    if value is None:
        raise AttributeError(
            f"the {role} ({type(model).__name__}) declares no {field}: a backbone must follow "
            "fokd_pyg.nn.contract"
        )
    return value


def distribution(model: nn.Module, role: str) -> str:
    """The declared ``output_distribution`` of ``model`` (laplace, gaussian, goal_heatmap)."""
    return str(declared(model, "output_distribution", role))


def require_taps(model: nn.Module, role: str, names: Sequence[str]) -> None:
    """Refuse ``model`` unless it has every tap of ``names`` (naming the missing one)."""
    available = find_taps(model)
    for name in names:
        if name not in available:
            raise KeyError(
                f"tap {name!r} is missing on the {role} ({type(model).__name__}); "
                f"it has {sorted(available)}"
            )
