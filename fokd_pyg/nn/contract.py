"""The backbone contract: what every trajectory predictor of the library declares.

Distillation, training and evaluation know no backbone by name; they read what the
backbone declares here. A backbone is an ``nn.Module`` whose ``forward(data)`` maps a
(batched) scene graph to a :class:`Prediction` and which declares, as class attributes:

* ``output_distribution``: the law of its modes, one of :data:`OUTPUT_DISTRIBUTIONS`
  (``laplace``: HiVT; ``gaussian``: VectorNet; ``goal_heatmap``: goal-based teachers);
* ``distill_taps``: the :class:`~fokd_pyg.nn.taps.Tap` names that feature KD matches;
* ``decoder_hidden_tap``: the tap of the decoder's hidden feature (``[N, K, D]``), which
  feeds output KD's adjusted-scale head;
* ``paper_schedules``: the ``(lambda_fd, lambda_od)`` schedule specs of the FOKD paper for
  this backbone (:func:`fokd_pyg.distill.schedule.parse_schedule`);
* ``recipes``: named training settings, at least ``"default"`` (the settings measured to
  train at this library's scale: a few thousand optimiser steps) and ``"paper"`` (the
  published ones), each a :class:`Recipe`;

and, per instance:

* ``requires_map``: True for the map-based teacher, False for the mapless student;
* ``historical_steps`` / ``future_steps``: observed and predicted steps ``T_obs`` /
  ``T_fut`` (taken from the data the model is built for);
* ``num_modes``: ``K``.

Every backbone's constructor takes ``input``, one of :data:`INPUTS`: ``"map"`` builds the
map-based teacher, ``"mapless"`` the mapless student (the same word as ``fokd train
--input`` and :attr:`~fokd_pyg.training.config.TrainConfig.input`). A backbone whose map
layer attends to scene-graph nodes reads the node type :data:`MAP_NODES` names for its
input: ``lane`` nodes with the map, the tracks' ``proxy`` nodes without.

Optionally a backbone declares ``reads_lane_edges = True`` (a class attribute; False
when absent) when its forward reads the lane -> lane edge types (``successor``,
``predecessor``, ``left``, ``right``): a source whose lane graph is costly to derive
(Argoverse 1 mini rebuilds it from the geometry) then derives it, and skips it for the
backbones that never look at it (:func:`fokd_pyg.nn.registry.reads_lane_edges`). It may
also define a classmethod ``graph_options(**model_kwargs) -> dict`` of extra
:func:`~fokd_pyg.graph.build_graph` arguments its runs' graphs are built with (LaneGCN:
``lane_dilations``, its dilated lane relations stored with each graph;
:func:`fokd_pyg.nn.registry.graph_options`).

Optionally a backbone defines its own loss, used instead of the library's prediction
loss (:func:`fokd_pyg.losses.prediction_loss`): ``prediction_loss(out, data) -> dict`` of
an output of its forward (``fokd train``, and the student's ``L_pred`` in distillation),
or ``training_loss(data) -> dict`` when the loss needs more than the output (a teacher
only). Both return scalars with at least ``"loss"``.

:func:`check_backbone` verifies all of it; the registry calls it on every model it builds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, TypedDict, runtime_checkable

from torch import Tensor, nn

__all__ = [
    "INPUTS",
    "MAP_NODES",
    "OUTPUT_DISTRIBUTIONS",
    "Backbone",
    "BackboneContractError",
    "Prediction",
    "Recipe",
    "check_backbone",
    "check_input",
]

#: A backbone's ``input``: the map-based teacher or the mapless student.
INPUTS = ("map", "mapless")

#: ``input`` -> the scene-graph node type that a map layer attends to.
MAP_NODES = {"map": "lane", "mapless": "proxy"}

#: Laws a backbone's output may follow.
OUTPUT_DISTRIBUTIONS = ("laplace", "gaussian", "goal_heatmap")


class Prediction(TypedDict):
    """A backbone's output for ``N`` agents, ``K`` modes, ``T`` future steps.

    * ``loc [N, K, T, 2]``: mode locations (means) in each agent's own frame;
    * ``scale [N, K, T, 2]``: positive per-axis scales (Laplace ``b`` or Gaussian ``sigma``);
    * ``pi [N, K]``: mode logits.
    """

    loc: Tensor
    scale: Tensor
    pi: Tensor


@dataclass(frozen=True)
class Recipe:
    """Training settings a backbone recommends; each field left None keeps the
    :class:`~fokd_pyg.training.config.TrainConfig` or ``DistillOptions`` default.

    Attributes:
        lr: Peak learning rate (cosine-annealed).
        epochs: Epochs.
        warmup_epochs: Epochs of linear learning-rate warm-up before the cosine.
        lambda_fd: Feature-KD schedule spec (None: the backbone's ``paper_schedules``).
        lambda_od: Output-KD schedule spec (None: the backbone's ``paper_schedules``).
        distill: Further ``DistillOptions`` fields (e.g. ``{"mode_matching": "winner"}``).
        source: Where the settings come from, in words (shown by ``--help``).
    """

    lr: float | None = None
    epochs: int | None = None
    warmup_epochs: float | None = None
    lambda_fd: str | None = None
    lambda_od: str | None = None
    distill: dict[str, Any] = field(default_factory=dict)
    source: str = ""


@runtime_checkable
class Backbone(Protocol):
    """The typed form of the contract in the module docstring."""

    output_distribution: ClassVar[str]
    distill_taps: ClassVar[tuple[str, ...]]
    decoder_hidden_tap: ClassVar[str]
    paper_schedules: ClassVar[tuple[str, str]]
    recipes: ClassVar[dict[str, Recipe]]
    historical_steps: int
    future_steps: int
    num_modes: int

    @property
    def requires_map(self) -> bool: ...

    def __call__(self, data: Any) -> Prediction: ...


def check_input(input: str, model: str) -> str:
    """``input`` if it is one of :data:`INPUTS`, else a ``ValueError`` naming ``model``."""
    if input not in INPUTS:
        raise ValueError(f"{model}: input must be 'map' or 'mapless', got {input!r}")
    return input


class BackboneContractError(TypeError):
    """A model does not satisfy the backbone contract."""


def _problems(model: nn.Module) -> list[str]:
    problems: list[str] = []
    if not isinstance(getattr(model, "reads_lane_edges", False), bool):
        problems.append("reads_lane_edges (a bool, when declared)")
    dist = getattr(model, "output_distribution", None)
    if dist not in OUTPUT_DISTRIBUTIONS:
        problems.append(f"output_distribution (one of {OUTPUT_DISTRIBUTIONS}, got {dist!r})")
    taps = getattr(model, "distill_taps", None)
    if not isinstance(taps, tuple) or not taps or not all(isinstance(t, str) for t in taps):
        problems.append(f"distill_taps (a non-empty tuple of tap names, got {taps!r})")
    hidden = getattr(model, "decoder_hidden_tap", None)
    if not isinstance(hidden, str) or not hidden:
        problems.append(f"decoder_hidden_tap (a tap name, got {hidden!r})")
    schedules = getattr(model, "paper_schedules", None)
    if (
        not isinstance(schedules, tuple)
        or len(schedules) != 2
        or not all(isinstance(s, str) for s in schedules)
    ):
        problems.append(f"paper_schedules (two schedule specs, got {schedules!r})")
    recipes = getattr(model, "recipes", None)
    if not isinstance(recipes, dict) or not {"default", "paper"} <= set(recipes):
        problems.append("recipes (a dict with 'default' and 'paper' Recipes)")
    elif not all(isinstance(r, Recipe) for r in recipes.values()):
        problems.append("recipes (every value a Recipe)")
    for name in ("historical_steps", "future_steps", "num_modes"):
        value = getattr(model, name, None)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            problems.append(f"{name} (a positive int, got {value!r})")
    if not isinstance(getattr(model, "requires_map", None), bool):
        problems.append("requires_map (a bool property)")
    return problems


def check_backbone(model: nn.Module, name: str | None = None) -> nn.Module:
    """Return ``model`` if it satisfies the contract.

    Also checks that every declared tap exists on the model.

    Raises:
        BackboneContractError: Naming the backbone and everything it lacks.
    """
    problems = _problems(model)
    if not problems:
        from fokd_pyg.nn.taps import find_taps

        available = find_taps(model)
        declared: Any = model
        wanted = [*declared.distill_taps, declared.decoder_hidden_tap]
        missing = [tap for tap in wanted if tap not in available]
        if missing:
            problems.append(f"taps {missing} it declares (it has {sorted(available)})")
    if problems:
        label = f"backbone {name!r} ({type(model).__name__})" if name else type(model).__name__
        raise BackboneContractError(
            f"{label} does not satisfy the backbone contract: it lacks " + "; ".join(problems)
        )
    return model
