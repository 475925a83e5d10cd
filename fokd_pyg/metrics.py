"""Forecasting metrics: minADE_K, minFDE_K, MR_K and brier-minFDE_K.

The Argoverse convention (that of the ``av2`` package and of HiVT's evaluation): among
the K predicted modes of an agent, pick the one with the smallest final displacement
error (FDE, the L2 error at the last step); every "min" metric is read off that mode.

* ``minFDE_K``: its FDE.
* ``minADE_K``: its ADE (mean L2 error over the steps), which can exceed the smallest ADE
  of any mode.
* ``MR_K``: 1 if its FDE exceeds the miss threshold (2.0 m), i.e. every mode misses.
* ``brier-minFDE_K``: its FDE plus ``(1 - p)^2``, ``p`` its probability after the K
  probabilities are normalised to sum to 1.

Ties go to the lowest mode index. The pure functions take ``pred [B, K, T, 2]`` and
``target [B, T, 2]`` for ``B`` agents and return one value per agent ``[B]``;
:class:`ForecastMetrics` accumulates them over an epoch and across
``torch.distributed`` processes.
"""

from __future__ import annotations

import math

import torch
import torch.distributed as dist
from torch import Tensor

from fokd_pyg.shapes import check_modes_and_target

__all__ = [
    "ForecastMetrics",
    "min_fde_mode",
    "brier_min_fde",
    "final_errors",
    "is_missed",
    "min_ade",
    "min_fde",
    "top_k_modes",
]


def _check(pred: Tensor, target: Tensor, prob: Tensor | None = None) -> None:
    b, k, t = check_modes_and_target(pred, target, ("pred", "target"), rows="B")
    if k == 0 or t == 0:
        raise ValueError(f"pred needs at least one mode and one step, got {list(pred.shape)}")
    if prob is not None:
        if prob.shape != (b, k):
            raise ValueError(f"prob must be [{b}, {k}], got {list(prob.shape)}")
        if not torch.isfinite(prob).all() or (prob < 0).any():
            raise ValueError("prob must be finite and non-negative")
        if (prob.sum(-1) <= 0).any():
            raise ValueError("prob of every agent must have a positive sum")


def final_errors(pred: Tensor, target: Tensor) -> Tensor:
    """FDE of every mode ``[B, K]``: L2 distance at the last step."""
    _check(pred, target)
    return torch.linalg.vector_norm(pred[:, :, -1] - target[:, None, -1], dim=-1)


def min_fde_mode(pred: Tensor, target: Tensor) -> Tensor:
    """Index ``[B]`` (long) of the mode with the smallest FDE (first one on ties)."""
    return final_errors(pred, target).argmin(dim=-1)


def _take(values: Tensor, mode: Tensor) -> Tensor:
    return values.gather(1, mode[:, None]).squeeze(1)


def min_fde(pred: Tensor, target: Tensor) -> Tensor:
    """minFDE ``[B]``: FDE of the minimum-FDE mode."""
    return final_errors(pred, target).min(dim=-1).values


def min_ade(pred: Tensor, target: Tensor) -> Tensor:
    """minADE ``[B]``: ADE (mean L2 over the steps) of the minimum-FDE mode."""
    ade = torch.linalg.vector_norm(pred - target[:, None], dim=-1).mean(dim=-1)
    return _take(ade, min_fde_mode(pred, target))


def is_missed(pred: Tensor, target: Tensor, threshold: float = 2.0) -> Tensor:
    """Miss ``[B]`` (bool): the minimum FDE is greater than ``threshold`` metres."""
    return min_fde(pred, target) > threshold


def brier_min_fde(pred: Tensor, target: Tensor, prob: Tensor) -> Tensor:
    """brier-minFDE ``[B]``: FDE + ``(1 - p)^2`` of the minimum-FDE mode.

    Args:
        pred: ``[B, K, T, 2]`` predicted positions.
        target: ``[B, T, 2]`` true positions.
        prob: ``[B, K]`` non-negative mode probabilities; normalised to sum to 1.
    """
    _check(pred, target, prob)
    fde = final_errors(pred, target)
    mode = fde.argmin(dim=-1)
    p = _take(prob / prob.sum(dim=-1, keepdim=True), mode)
    return _take(fde, mode) + (1.0 - p) ** 2


def top_k_modes(pred: Tensor, prob: Tensor | None, k: int) -> tuple[Tensor, Tensor | None]:
    """Keep the ``k`` most probable modes: ``pred [B, K', T, 2] -> [B, k, T, 2]``.

    With ``K' == k`` the input is returned unchanged; ``K' > k`` needs ``prob [B, K']``
    (returned as ``[B, k]``, not renormalised); ``K' < k`` is an error.
    """
    modes = pred.shape[1]
    if modes == k:
        return pred, prob
    if modes < k:
        raise ValueError(f"need at least {k} modes for K = {k}, got {modes}")
    if prob is None:
        raise ValueError(f"choosing {k} of {modes} modes needs their probabilities")
    index = prob.topk(k, dim=-1).indices
    chosen = pred.gather(1, index[:, :, None, None].expand(-1, -1, *pred.shape[2:]))
    return chosen, prob.gather(1, index)


class ForecastMetrics:
    """minADE_K, minFDE_K, MR_K and brier-minFDE_K accumulated over batches.

    Sums and counts are kept in float64 on the CPU; :meth:`compute` adds them up over
    all ``torch.distributed`` processes when a process group is initialised, so every
    rank gets the metrics of the whole epoch.

    Args:
        k: Number of modes scored. A model with more modes is scored on its ``k`` most
            probable ones (probabilities renormalised over those); fewer is an error.
        miss_threshold: Miss distance for ``MR_K`` in metres.

    Example::

        metrics = ForecastMetrics(k=6)
        for batch in loader:
            metrics.update(pred, target, prob)  # [B, K, T, 2], [B, T, 2], [B, K]
        print(metrics.compute())  # {'minADE_6': ..., 'minFDE_6': ..., 'MR_6': ..., ...}
    """

    def __init__(self, k: int = 6, miss_threshold: float = 2.0) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = k
        self.miss_threshold = float(miss_threshold)
        # ADE, FDE, misses, brier-FDE sums; agents scored; agents scored with brier
        self._state = torch.zeros(6, dtype=torch.float64)

    @property
    def names(self) -> tuple[str, str, str, str]:
        """Metric names with ``K`` filled in, in the order of :meth:`compute`."""
        k = self.k
        return f"minADE_{k}", f"minFDE_{k}", f"MR_{k}", f"brier-minFDE_{k}"

    @property
    def count(self) -> int:
        """Agents accumulated by this process since the last :meth:`reset`."""
        return int(self._state[4].item())

    def reset(self) -> None:
        """Forget everything accumulated."""
        self._state.zero_()

    @torch.no_grad()
    def update(
        self,
        pred: Tensor,
        target: Tensor,
        prob: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> None:
        """Add a batch of scored (e.g. focal) agents.

        Args:
            pred: ``[B, K', T, 2]`` predicted positions, ``K' >= k``.
            target: ``[B, T, 2]`` true positions, same frame as ``pred``.
            prob: ``[B, K']`` mode probabilities (or any non-negative weights); needed
                for brier-minFDE and when ``K' > k``.
            valid: ``[B, T]`` or ``[B]`` bool; an agent is scored only when its whole
                future is valid (the Argoverse focal agents always are), the others are
                skipped.
        """
        _check(pred, target, prob)
        pred, prob = top_k_modes(pred.detach(), None if prob is None else prob.detach(), self.k)
        target = target.detach()
        if valid is not None:
            if valid.shape not in ((pred.shape[0],), tuple(target.shape[:2])):
                raise ValueError(
                    f"valid must be [B] or [B, T] = {list(target.shape[:2])}, "
                    f"got {list(valid.shape)}"
                )
            keep = valid.bool() if valid.dim() == 1 else valid.bool().all(dim=-1)
            pred, target = pred[keep], target[keep]
            prob = None if prob is None else prob[keep]
        if pred.shape[0] == 0:
            return
        fde = final_errors(pred, target)
        mode = fde.argmin(dim=-1)
        ade = torch.linalg.vector_norm(pred - target[:, None], dim=-1).mean(dim=-1)
        best_fde = _take(fde, mode).double()
        n = best_fde.new_tensor(float(pred.shape[0]))
        if prob is None:
            brier = n_brier = torch.zeros_like(n)
        else:
            p = _take(prob / prob.sum(dim=-1, keepdim=True), mode).double()
            brier, n_brier = (best_fde + (1.0 - p) ** 2).sum(), n
        misses = (best_fde > self.miss_threshold).double().sum()
        ade_sum = _take(ade, mode).double().sum()
        state = torch.stack([ade_sum, best_fde.sum(), misses, brier, n, n_brier])
        self._state += state.cpu()  # one device -> host copy per batch

    def all_reduce(self, group: dist.ProcessGroup | None = None) -> Tensor:
        """The state ``[6]`` summed over the processes of ``group`` (a copy).

        Without an initialised process group this is a copy of the local state. With the
        NCCL backend the sum travels through the current CUDA device.
        """
        state = self._state.clone()
        if not (dist.is_available() and dist.is_initialized()):
            return state
        if dist.get_world_size(group) == 1:
            return state
        if dist.get_backend(group) == "nccl":
            on_device = state.to(torch.device("cuda", torch.cuda.current_device()))
            dist.all_reduce(on_device, group=group)
            return on_device.cpu()
        dist.all_reduce(state, group=group)
        return state

    def compute(self, sync: bool = True) -> dict[str, float]:
        """``{minADE_K, minFDE_K, MR_K, brier-minFDE_K}`` means over the agents seen.

        Args:
            sync: Sum over all ``torch.distributed`` processes first (when initialised);
                every process must then call it.

        A metric with no agent is NaN (brier-minFDE also when no batch had ``prob``).
        """
        state = self.all_reduce() if sync else self._state.clone()
        count, brier_count = state[4].item(), state[5].item()
        ade, fde, miss, brier = self.names

        def mean(total: Tensor, n: float) -> float:
            return total.item() / n if n > 0 else math.nan

        return {
            ade: mean(state[0], count),
            fde: mean(state[1], count),
            miss: mean(state[2], count),
            brier: mean(state[3], brier_count),
        }
