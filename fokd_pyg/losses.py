"""Prediction losses: winner-takes-all regression NLL and soft-target mode classification.

This is HiVT's training loss, written for the model output protocol shared by every
backbone (``N`` agents, ``K`` modes, ``T`` future steps):

* ``out["loc"]`` ``[N, K, T, 2]`` and ``out["scale"]`` ``[N, K, T, 2]`` (positive:
  Laplace ``b`` or Gaussian ``sigma``) in each agent's own frame;
* ``out["pi"]`` ``[N, K]`` mode logits;
* targets ``y`` ``[N, T, 2]`` in the same frame and ``valid`` ``[N, T]`` bool
  (``~padding_mask[:, T_obs:]``).

The loss, as the official HiVT trains:

1. the best mode of each agent is the one with the smallest L2 error summed over its
   valid future steps;
2. regression: the NLL of that mode, averaged over every valid (agent, step,
   coordinate) element of the batch (pooled, not per agent first);
3. classification: cross-entropy of the mode logits against the detached soft target
   ``softmax_k(-(summed L2 of mode k) / valid steps)``, averaged over the agents with at
   least one valid future step;
4. total = regression + classification.

Per-element NLLs (constants kept, so the values are true negative log-densities):

* Laplace: ``log(2 b) + |y - mu| / b``;
* Gaussian: ``0.5 * log(2 pi sigma^2) + (y - mu)^2 / (2 sigma^2)``.

The scale is clamped at ``eps = 1e-6`` *without* gradient, as HiVT does (it clamps a clone
in place under ``no_grad``): the forward value is the clamped one, the backward pass
treats the clamp as the identity.

A batch with no valid future step at all gives zero losses that are still connected to
the graph (HiVT would give NaN there).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor
from torch_geometric.data import HeteroData

from fokd_pyg.shapes import check_modes_and_target

__all__ = [
    "DISTRIBUTIONS",
    "agent_frame_targets",
    "training_targets",
    "min_l2_mode",
    "gaussian_nll",
    "kd_element_nll",
    "laplace_nll",
    "nll",
    "prediction_loss",
    "soft_target_cross_entropy",
]

#: Output distributions the regression losses know.
DISTRIBUTIONS: tuple[str, ...] = ("laplace", "gaussian")

_LOG_2PI = math.log(2.0 * math.pi)


def _clamp_no_grad(scale: Tensor, eps: float) -> Tensor:
    """``scale`` clamped at ``eps`` in value; the gradient passes as through the identity."""
    return scale + (scale.clamp(min=eps) - scale).detach()


def laplace_nll(loc: Tensor, scale: Tensor, target: Tensor, eps: float = 1e-6) -> Tensor:
    """Elementwise Laplace NLL ``log(2 b) + |y - mu| / b``, any broadcastable shape.

    Args:
        loc: Location ``mu``.
        scale: Scale ``b`` (positive; clamped at ``eps`` without gradient).
        target: Observation ``y``.
        eps: Smallest scale used in the forward value.
    """
    b = _clamp_no_grad(scale, eps)
    return torch.log(2.0 * b) + (target - loc).abs() / b


def gaussian_nll(loc: Tensor, scale: Tensor, target: Tensor, eps: float = 1e-6) -> Tensor:
    """Elementwise Gaussian NLL ``0.5 log(2 pi sigma^2) + (y - mu)^2 / (2 sigma^2)``.

    Args:
        loc: Mean ``mu``.
        scale: Standard deviation ``sigma`` (positive; clamped at ``eps`` without gradient).
        target: Observation ``y``.
        eps: Smallest ``sigma`` used in the forward value.
    """
    sigma = _clamp_no_grad(scale, eps)
    return 0.5 * _LOG_2PI + torch.log(sigma) + (target - loc).square() / (2.0 * sigma.square())


def nll(distribution: str, loc: Tensor, scale: Tensor, target: Tensor, eps: float = 1e-6) -> Tensor:
    """Elementwise NLL of ``distribution`` (``"laplace"`` or ``"gaussian"``)."""
    if distribution == "laplace":
        return laplace_nll(loc, scale, target, eps)
    if distribution == "gaussian":
        return gaussian_nll(loc, scale, target, eps)
    raise ValueError(
        f"unknown output distribution {distribution!r}; expected one of {DISTRIBUTIONS}"
    )


def kd_element_nll(diff: Tensor, scale: Tensor, distribution: str) -> Tensor:
    """Elementwise NLL without its constants, as output KD scores teacher samples.

    Laplace ``log s + |d| / s``; Gaussian ``log s + d^2 / (2 s^2)`` (the NLLs less
    ``log 2`` and ``0.5 log 2 pi``, which change no gradient); no clamp on ``scale``.

    Args:
        diff: ``x - mu``, any shape.
        scale: Positive scale, broadcastable to ``diff``.
        distribution: ``"laplace"`` or ``"gaussian"``.
    """
    if distribution == "laplace":
        return torch.log(scale) + diff.abs() / scale
    if distribution == "gaussian":
        return torch.log(scale) + diff.square() / (2.0 * scale.square())
    raise ValueError(
        f"unknown output distribution {distribution!r}; expected one of {DISTRIBUTIONS}"
    )


def min_l2_mode(loc: Tensor, y: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Winner-takes-all mode per agent.

    Args:
        loc: ``[N, K, T, 2]`` predicted positions.
        y: ``[N, T, 2]`` targets.
        valid: ``[N, T]`` bool, steps that count.

    Returns:
        ``(index [N], l2 [N, K])``: the best mode (smallest summed L2 over valid steps;
        the first one on ties) and the summed L2 of every mode.
    """
    _check_shapes(loc, y, valid)
    dist = torch.linalg.vector_norm(loc - y.unsqueeze(1), dim=-1)  # [N, K, T]
    l2 = (dist * valid.unsqueeze(1).to(dist.dtype)).sum(dim=-1)
    return l2.argmin(dim=-1), l2


def soft_target_cross_entropy(logits: Tensor, target: Tensor) -> Tensor:
    """Cross-entropy against a soft target distribution, per row.

    Args:
        logits: ``[N, K]`` unnormalised log-probabilities.
        target: ``[N, K]`` probabilities (rows sum to one).

    Returns:
        ``[N]``: ``-sum_k target_k * log_softmax(logits)_k``.
    """
    return -(target * F.log_softmax(logits, dim=-1)).sum(dim=-1)


def prediction_loss(
    out: dict[str, Tensor],
    y: Tensor,
    valid: Tensor,
    distribution: str = "laplace",
    eps: float = 1e-6,
) -> dict[str, Tensor]:
    """HiVT's training loss (see the module docstring).

    Args:
        out: Model output with ``loc``/``scale`` ``[N, K, T, 2]`` and ``pi`` ``[N, K]``.
        y: ``[N, T, 2]`` targets in the agents' frames.
        valid: ``[N, T]`` bool, valid future steps.
        distribution: ``"laplace"`` or ``"gaussian"``.
        eps: Scale clamp (without gradient).

    Returns:
        ``{"reg": ..., "cls": ..., "loss": reg + cls}``, scalars.
    """
    loc, scale, pi = out["loc"], out["scale"], out["pi"]
    if scale.shape != loc.shape:
        raise ValueError(f"scale has shape {list(scale.shape)}, loc {list(loc.shape)}")
    if pi.shape != loc.shape[:2]:
        raise ValueError(f"pi has shape {list(pi.shape)}, expected {list(loc.shape[:2])}")
    index, l2 = min_l2_mode(loc, y, valid)
    rows = torch.arange(loc.shape[0], device=loc.device)
    best_loc, best_scale = loc[rows, index], scale[rows, index]  # [N, T, 2]
    element = nll(distribution, best_loc[valid], best_scale[valid], y[valid], eps)  # [V, 2]
    reg = element.mean() if element.numel() else (loc.sum() + scale.sum()) * 0.0

    steps = valid.sum(dim=-1)
    has_future = steps > 0
    if has_future.any():
        soft = F.softmax(-l2[has_future] / steps[has_future].unsqueeze(-1), dim=-1).detach()
        cls = soft_target_cross_entropy(pi[has_future], soft).mean()
    else:
        cls = pi.sum() * 0.0
    return {"reg": reg, "cls": cls, "loss": reg + cls}


def agent_frame_targets(
    batch: HeteroData, historical_steps: int | None = None
) -> tuple[Tensor, Tensor]:
    """Targets of a :class:`~fokd_pyg.graph.SceneGraph` batch in each agent's own frame.

    ``agent.y`` (scene frame, relative to the current position) is rotated by minus each
    agent's ``heading``, the frame HiVT predicts in; ``valid`` is the future part of
    ``~padding_mask``.

    Args:
        batch: A graph (or batch) with ``agent.y [N, T_fut, 2]``, ``agent.heading [N]``
            and ``agent.padding_mask [N, T_obs + T_fut]``.
        historical_steps: ``T_obs``; inferred from the shapes when None.

    Returns:
        ``(y [N, T_fut, 2], valid [N, T_fut])``.
    """
    agent = batch["agent"]  # type: ignore[index]
    y, heading, padding = agent.y, agent.heading, agent.padding_mask
    t_fut = y.shape[1]
    t_obs = padding.shape[1] - t_fut if historical_steps is None else historical_steps
    valid = ~padding[:, t_obs : t_obs + t_fut]
    cos, sin = torch.cos(heading).unsqueeze(-1), torch.sin(heading).unsqueeze(-1)
    rotated = torch.stack(
        [y[..., 0] * cos + y[..., 1] * sin, -y[..., 0] * sin + y[..., 1] * cos], -1
    )
    return rotated, valid


def training_targets(model: object, batch: HeteroData) -> tuple[Tensor, Tensor]:
    """``(y [N, T_fut, 2], valid [N, T_fut])`` that ``model`` is trained on:
    ``model.targets(batch)`` where the model defines it (a VectorNet trained on focal
    agents only masks the others out), else :func:`agent_frame_targets`."""
    own = getattr(model, "targets", None)
    return own(batch) if callable(own) else agent_frame_targets(batch)


def _check_shapes(loc: Tensor, y: Tensor, valid: Tensor) -> None:
    n, _, t = check_modes_and_target(loc, y, ("loc", "y"))
    if valid.shape != (n, t) or valid.dtype != torch.bool:
        raise ValueError(f"valid must be bool [{n}, {t}], got {valid.dtype} {list(valid.shape)}")
