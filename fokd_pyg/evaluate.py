"""Evaluation: minADE / minFDE / MR / brier-minFDE at K modes, on the focal agents (the
default) or on every scored agent (``agents="scored"``: Argoverse 2's scored and focal
tracks, those observed over their whole future)."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData
from tqdm.auto import tqdm

from fokd_pyg.losses import agent_frame_targets
from fokd_pyg.metrics import ForecastMetrics

__all__ = ["AGENTS", "evaluate", "focal_predictions", "format_metrics", "scored_predictions"]

#: Whose predictions :func:`evaluate` scores.
AGENTS = ("focal", "scored")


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


def scored_predictions(batch: HeteroData, out: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """As :func:`focal_predictions`, for every scored agent (``agent.is_scored``) whose
    whole future is observed: ``pred [S, K, T, 2]``, ``target [S, T, 2]``, ``prob [S, K]``."""
    agent = batch["agent"]
    y, valid = agent_frame_targets(batch)
    rows = agent.is_scored & valid.all(dim=-1)
    prob = torch.softmax(out["pi"][rows], dim=-1)
    return out["loc"][rows], y[rows], prob


@torch.no_grad()
def evaluate(
    model: nn.Module,
    loader: Iterable,
    k: int = 6,
    device: str | torch.device = "cpu",
    progress: bool = False,
    agents: str = "focal",
) -> dict[str, float]:
    """Metrics of ``model`` over ``loader`` (reduced across processes when distributed),
    on the focal agents or, with ``agents="scored"``, every scored agent."""
    if agents not in AGENTS:
        raise ValueError(f"agents must be one of {AGENTS}, got {agents!r}")
    pick = focal_predictions if agents == "focal" else scored_predictions
    was_training = model.training
    model.eval()
    metrics = ForecastMetrics(k=k)
    for batch in tqdm(loader, desc="eval", disable=not progress, unit="batch", leave=False):
        batch = batch.to(device)
        pred, target, prob = pick(batch, model(batch))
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
