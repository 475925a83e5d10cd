"""Training objectives: what the training loop minimises.

An objective is an ``nn.Module`` whose ``forward(batch, epoch)`` returns a dict of
scalar tensors with at least ``"loss"``, and whose ``predictor`` is the network that is
evaluated and exported. :class:`PredictionObjective` trains a backbone alone;
:class:`fokd_pyg.distill.Distiller` adds distillation.
"""

from __future__ import annotations

from torch import Tensor, nn

from fokd_pyg.losses import prediction_loss, training_targets

__all__ = ["PredictionObjective", "predictor_of"]


class PredictionObjective(nn.Module):
    """The backbone's own loss (WTA regression NLL + soft-target mode classification)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    @property
    def predictor(self) -> nn.Module:
        return self.model

    def forward(self, batch: object, epoch: int = 0) -> dict[str, Tensor]:
        out = self.model(batch)
        y, valid = training_targets(self.model, batch)
        losses = prediction_loss(out, y, valid, self.model.output_distribution)
        return {"loss": losses["loss"], "reg": losses["reg"], "cls": losses["cls"]}


def predictor_of(objective: nn.Module) -> nn.Module:
    """The evaluated network of an objective (``predictor``, else a distiller's ``student``)."""
    module = getattr(objective, "module", objective)  # unwrap DistributedDataParallel
    for name in ("predictor", "student"):
        if hasattr(module, name):
            return getattr(module, name)
    raise AttributeError(f"{type(module).__name__} has neither .predictor nor .student")
