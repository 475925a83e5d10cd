"""Evaluation on the focal agents: minADE / minFDE / MR / brier-minFDE at K modes."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData
from tqdm.auto import tqdm

from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.metrics import ForecastMetrics

__all__ = ["evaluate", "focal_predictions", "format_metrics"]


def focal_predictions(batch: HeteroData, out: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """The focal agents' predictions of a batch, in their own frames.

    Returns:
        ``pred [B, K, T, 2]``, ``target [B, T, 2]`` and mode probabilities ``prob [B, K]``
        for the ``B`` scenes of the batch (distances are frame-independent).
    """
    focal = batch["agent"].focal_index  # type: ignore[index]
    y, _ = agent_frame_targets(batch)
    prob = torch.softmax(out["pi"][focal], dim=-1)
    return out["loc"][focal], y[focal], prob


@torch.no_grad()
def evaluate(
    model: nn.Module,
    loader: Iterable,
    k: int = 6,
    device: str | torch.device = "cpu",
    progress: bool = False,
) -> dict[str, float]:
    """Metrics of ``model`` over ``loader`` (reduced across processes when distributed)."""
    was_training = model.training
    model.eval()
    metrics = ForecastMetrics(k=k)
    for batch in tqdm(loader, desc="eval", disable=not progress, unit="batch", leave=False):
        batch = batch.to(device)
        pred, target, prob = focal_predictions(batch, model(batch))
        metrics.update(pred, target, prob)
    model.train(was_training)
    return metrics.compute()


def format_metrics(rows: dict[str, dict[str, float]]) -> str:
    """An aligned table: one row per model, one column per metric."""
    if not rows:
        return ""
    columns = list(next(iter(rows.values())))
    width = max(12, *(len(name) for name in rows))
    lines = [f"{'model':<{width}}" + "".join(f"{c:>16}" for c in columns)]
    for name, values in rows.items():
        lines.append(f"{name:<{width}}" + "".join(f"{values[c]:>16.4f}" for c in columns))
    return "\n".join(lines)
