"""Training objectives: what the training loop minimises.

An objective (:class:`Objective`) is an ``nn.Module`` whose ``forward(batch, epoch)``
returns a dict of scalar tensors with at least ``"loss"``, and whose ``predictor`` is the
network that is evaluated and exported. :class:`PredictionObjective` trains a backbone
alone; :class:`fokd_pyg.distill.run.DistillObjective` adds distillation. An objective may
also define ``prepare_dataset(dataset, progress) -> dataset`` (the teacher cache does).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.losses import prediction_loss, training_targets

__all__ = ["Objective", "PredictionObjective", "backbone_loss", "predictor_of"]


@runtime_checkable
class Objective(Protocol):
    """What the training loop trains: named losses of a batch and the trained network."""

    @property
    def predictor(self) -> nn.Module: ...

    def __call__(self, batch: HeteroData, epoch: int = 0) -> dict[str, Tensor]: ...


class PredictionObjective(nn.Module):
    """The backbone's training loss (see :func:`backbone_loss`), or its own
    ``training_loss(batch)`` when it defines one (a loss that needs more than the
    output: DenseTNT's goal heat map)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    @property
    def predictor(self) -> nn.Module:
        return self.model

    def forward(self, batch: HeteroData, epoch: int = 0) -> dict[str, Tensor]:
        own = getattr(self.model, "training_loss", None)
        if own is not None:
            return dict(own(batch))
        return backbone_loss(self.model, self.model(batch), batch)


def backbone_loss(model: nn.Module, out: dict[str, Tensor], batch: HeteroData) -> dict[str, Tensor]:
    """The loss of ``model``'s output ``out`` on ``batch``: the backbone's own
    ``prediction_loss(out, batch)`` when it defines one (LaneGCN's), else the library's
    (WTA regression NLL + soft-target mode classification on ``targets(batch)``,
    :func:`fokd_pyg.losses.prediction_loss`). At least ``loss``, ``reg`` and ``cls``."""
    own = getattr(model, "prediction_loss", None)
    if own is not None:
        return dict(own(out, batch))
    y, valid = training_targets(model, batch)
    losses = prediction_loss(out, y, valid, str(model.output_distribution))
    return {"loss": losses["loss"], "reg": losses["reg"], "cls": losses["cls"]}


def predictor_of(objective: nn.Module) -> nn.Module:
    """The evaluated network of an :class:`Objective` (unwrapping DistributedDataParallel)."""
    module = getattr(objective, "module", objective)
    if not isinstance(module, Objective):
        raise TypeError(f"{type(module).__name__} is not a training objective (no .predictor)")
    return module.predictor
