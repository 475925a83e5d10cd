"""LaneGCN's training loss: smooth-L1 regression of the best mode, max-margin scores.

For ``N`` agents, ``K`` modes and ``T`` steps (``loc [N, K, T, 2]``, scores
``pi [N, K]``, targets ``y [N, T, 2]``, ``valid [N, T]``), over the agents with a valid
step after the first (LaneGCN keeps an agent when ``max_t(valid_t + 0.1 t / T) > 1``, so
one seen only at the first future step is left out):

1. the best mode ``k*`` is the one whose position at the agent's *last valid step*
   lies closest to the target there (distance ``d_k``);
2. regression: smooth-L1 (beta 1) between ``loc[k*]`` and ``y``, summed over the valid
   steps and both coordinates, divided by the number of valid steps;
3. classification: for the agents with ``d_{k*} < cls_th`` and each mode with
   ``d_k - d_{k*} > cls_ignore``, the margin ``pi_{k*} - pi_k``; every such margin below
   ``margin`` adds ``margin - (pi_{k*} - pi_k)``; the sum is divided by the number of
   margins that added (hinge terms that are zero are not counted);
4. ``loss = cls_coef * cls + reg_coef * reg``.

LaneGCN computes it in world coordinates; the smooth-L1 is not rotation invariant, so
this, computed in whatever frame ``loc`` and ``y`` share (each agent's own frame in the
library), differs from it by the rotation.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.shapes import check_modes_and_target

__all__ = ["LaneGCNLoss", "lanegcn_loss", "last_step_mode"]

_TINY = 1e-10


def last_step_mode(loc: Tensor, y: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Best mode by the distance at each agent's last valid step.

    Args:
        loc: ``[N, K, T, 2]``; ``y [N, T, 2]``; ``valid [N, T]`` bool.

    Returns:
        ``(has [N] bool, best [N'], dist [N', K])`` for the ``N'`` agents with a valid step
        after the first (module docstring): ``has`` marks them, ``dist`` is every mode's
        distance at their last valid step.
    """
    n, _, t = check_modes_and_target(loc, y, ("loc", "y"))
    if valid.shape != (n, t) or valid.dtype != torch.bool:
        raise ValueError(f"valid must be bool [{n}, {t}], got {valid.dtype} {list(valid.shape)}")
    steps = torch.arange(t, device=loc.device)
    has = valid[:, 1:].any(dim=1)
    last = torch.where(valid, steps, -1).amax(dim=1)[has]
    rows = torch.arange(int(has.sum()), device=loc.device)
    at_last = loc[has][rows, :, last]  # [N', K, 2]
    dist = torch.linalg.vector_norm(at_last - y[has][rows, last].unsqueeze(1), dim=-1)
    return has, dist.argmin(dim=1), dist


def lanegcn_loss(
    loc: Tensor,
    pi: Tensor,
    y: Tensor,
    valid: Tensor,
    cls_th: float = 2.0,
    cls_ignore: float = 0.2,
    margin: float = 0.2,
    cls_coef: float = 1.0,
    reg_coef: float = 1.0,
) -> dict[str, Tensor]:
    """LaneGCN's loss (see the module docstring).

    Args:
        loc: ``[N, K, T, 2]`` positions; ``pi [N, K]`` mode scores.
        y: ``[N, T, 2]`` targets in the frame of ``loc``; ``valid [N, T]`` bool.
        cls_th: Largest best-mode distance (m) for which the scores are trained.
        cls_ignore: Modes closer than this (m) to the best one are not pushed down.
        margin: Hinge margin of the score differences.
        cls_coef: Weight of the classification term.
        reg_coef: Weight of the regression term.

    Returns:
        ``{"loss", "cls", "reg"}`` scalars and the counts ``{"num_cls", "num_reg"}``.
    """
    if pi.shape != loc.shape[:2]:
        raise ValueError(f"pi has shape {list(pi.shape)}, expected {list(loc.shape[:2])}")
    has, best, dist = last_step_mode(loc, y, valid)
    rows = torch.arange(best.shape[0], device=loc.device)
    scores = pi[has]
    min_dist = dist[rows, best]
    diff = scores[rows, best].unsqueeze(1) - scores  # [N', K]
    pushed = (min_dist < cls_th).unsqueeze(1) & (dist - min_dist.unsqueeze(1) > cls_ignore)
    active = pushed & (diff < margin)
    num_cls = active.sum()
    cls_sum = (margin - diff)[active].sum()

    steps = valid[has]
    best_loc = loc[has][rows, best]  # [N', T, 2]
    reg_sum = F.smooth_l1_loss(best_loc[steps], y[has][steps], reduction="sum")
    num_reg = steps.sum()
    zero = (loc.sum() + pi.sum()) * 0.0
    cls = cls_coef * (cls_sum + zero) / (num_cls + _TINY)
    reg = reg_coef * (reg_sum + zero) / (num_reg + _TINY)
    return {"loss": cls + reg, "cls": cls, "reg": reg, "num_cls": num_cls, "num_reg": num_reg}


class LaneGCNLoss(nn.Module):
    """:func:`lanegcn_loss` with LaneGCN's thresholds as module settings.

    ``forward(out, y, valid)`` reads ``out["loc"]`` and ``out["pi"]`` of a
    :class:`~fokd_pyg.nn.lanegcn.LaneGCN` (``y``, ``valid`` as
    :func:`fokd_pyg.losses.agent_frame_targets` gives them).
    """

    def __init__(
        self,
        cls_th: float = 2.0,
        cls_ignore: float = 0.2,
        margin: float = 0.2,
        cls_coef: float = 1.0,
        reg_coef: float = 1.0,
    ) -> None:
        super().__init__()
        self.cls_th, self.cls_ignore, self.margin = cls_th, cls_ignore, margin
        self.cls_coef, self.reg_coef = cls_coef, reg_coef

    def forward(self, out: dict[str, Tensor], y: Tensor, valid: Tensor) -> dict[str, Tensor]:
        return lanegcn_loss(
            out["loc"],
            out["pi"],
            y,
            valid,
            self.cls_th,
            self.cls_ignore,
            self.margin,
            self.cls_coef,
            self.reg_coef,
        )
