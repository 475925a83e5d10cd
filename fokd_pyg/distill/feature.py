"""Variational feature distillation for one named tap.

The student's feature ``f_s`` (``[M, D_s]``, after a training-only MLP projector for
taps such as ``map`` whose student and teacher branches differ) is matched to the
teacher's ``f_t`` (``[M, D_t]``) with the Gaussian negative log-likelihood of the
teacher feature, per element::

    0.5 * log(d^2) + (f_t - f_s)^2 / (2 * d^2)

where ``d^2 = softplus(W f_s + b) + min_variance`` comes from a training-only variance
head on the (unprojected) student feature, positive by construction. This is the
Gaussian NLL of variational information distillation, without its constant
``0.5 log(2 pi)``. The paper's Eq. 1 writes the second term as ``(f_t - f_s)^2 / d^2``
(no factor 2); we keep the 2 so the loss is a true (shifted) NLL and, at ``d = 1``, equals
the plain L2 below exactly.

The head starts at ``W = 0`` and ``b`` chosen so that ``d^2 = init_variance`` (default
1) everywhere: the first steps behave like the L2 loss, the head then learns where the
student cannot follow the teacher and down-weights those elements.

``variational=False`` is the "without VR" ablation (FitNets' L2): ``0.5 * (f_t - f_s)^2``
per element, the same expression with ``d = 1`` and no variance head.

The loss is averaged over every element of the rows that count: those the student's
and the teacher's masks both keep (padding, agents without history drop out). The
teacher feature is always detached.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.nn.taps import TapRecord

__all__ = [
    "FeatureDistillation",
    "Projector",
    "VarianceHead",
    "gaussian_feature_nll",
    "l2_feature_loss",
]


def gaussian_feature_nll(student: Tensor, teacher: Tensor, variance: Tensor) -> Tensor:
    """Elementwise ``0.5 log(d^2) + (f_t - f_s)^2 / (2 d^2)``; all inputs broadcastable."""
    return 0.5 * torch.log(variance) + (teacher - student).square() / (2.0 * variance)


def l2_feature_loss(student: Tensor, teacher: Tensor) -> Tensor:
    """Elementwise ``0.5 (f_t - f_s)^2`` (FitNets; the NLL above at ``d = 1``)."""
    return 0.5 * (teacher - student).square()


class VarianceHead(nn.Module):
    """Positive per-element variance ``d^2 = softplus(W f + b) + min_variance``.

    Args:
        in_dim: Student feature width ``D_s``.
        out_dim: Teacher feature width ``D_t``.
        init_variance: ``d^2`` of every element at initialisation (``W = 0``).
        min_variance: Floor added after the softplus.
    """

    def __init__(
        self, in_dim: int, out_dim: int, init_variance: float = 1.0, min_variance: float = 1e-4
    ) -> None:
        super().__init__()
        if not init_variance > min_variance > 0:
            raise ValueError(
                f"need init_variance > min_variance > 0, got {init_variance}, {min_variance}"
            )
        self.min_variance = min_variance
        self.linear = nn.Linear(in_dim, out_dim)
        with torch.no_grad():
            self.linear.weight.zero_()
            # softplus^-1(v) = log(exp(v) - 1), computed stably.
            v = init_variance - min_variance
            self.linear.bias.fill_(v + math.log(-math.expm1(-v)))

    def forward(self, feature: Tensor) -> Tensor:
        """``[M, ..., D_s]`` -> variance ``[M, ..., D_t]``."""
        return F.softplus(self.linear(feature)) + self.min_variance


class Projector(nn.Module):
    """Training-only MLP ``Linear -> LayerNorm -> ReLU -> Linear`` from ``D_s`` to ``D_t``."""

    def __init__(self, in_dim: int, out_dim: int, hidden_dim: int | None = None) -> None:
        super().__init__()
        hidden = hidden_dim or max(in_dim, out_dim)
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, out_dim),
        )

    def forward(self, feature: Tensor) -> Tensor:
        """``[M, ..., D_s]`` -> ``[M, ..., D_t]``."""
        return self.mlp(feature)


def _combined_mask(name: str, rows: int, *masks: Tensor | None) -> Tensor | None:
    out: Tensor | None = None
    for mask in masks:
        if mask is None:
            continue
        if mask.dim() != 1 or mask.shape[0] != rows or mask.dtype != torch.bool:
            raise ValueError(
                f"tap {name!r}: mask must be bool [{rows}], got {mask.dtype} {list(mask.shape)}"
            )
        out = mask if out is None else out & mask
    return out


class FeatureDistillation(nn.Module):
    """Feature KD loss of one tap, with its training-only projector and variance head.

    Args:
        name: The tap's name (named in errors).
        student_dim: Student feature width ``D_s``.
        teacher_dim: Teacher feature width ``D_t``.
        project: Pass the student feature through a :class:`Projector` first.
        variational: Gaussian NLL with a :class:`VarianceHead`; False: plain L2.
        hidden_dim: Projector width (``max(D_s, D_t)`` when None).
        init_variance: Initial ``d^2`` of the variance head.
        min_variance: Variance floor.

    Without ``project``, ``D_s`` must equal ``D_t``.
    """

    def __init__(
        self,
        name: str,
        student_dim: int,
        teacher_dim: int,
        project: bool = False,
        variational: bool = True,
        hidden_dim: int | None = None,
        init_variance: float = 1.0,
        min_variance: float = 1e-4,
    ) -> None:
        super().__init__()
        if not project and student_dim != teacher_dim:
            raise ValueError(
                f"tap {name!r}: student width {student_dim} != teacher width {teacher_dim}; "
                "project it (projected_taps) or match the widths"
            )
        self.name = name
        self.student_dim = student_dim
        self.teacher_dim = teacher_dim
        self.variational = variational
        self.projector = Projector(student_dim, teacher_dim, hidden_dim) if project else None
        self.variance = (
            VarianceHead(student_dim, teacher_dim, init_variance, min_variance)
            if variational
            else None
        )

    def forward(
        self, student: TapRecord | Tensor, teacher: TapRecord | Tensor, mask: Tensor | None = None
    ) -> Tensor:
        """Scalar loss of ``student`` ``[M, ..., D_s]`` against ``teacher`` ``[M, ..., D_t]``.

        Args:
            student: The student's feature (its record's mask is applied).
            teacher: The teacher's feature (detached; its record's mask is applied).
            mask: Optional extra ``[M]`` bool mask of rows that count.

        Raises:
            ValueError: the projected student shape differs from the teacher's (both shapes
                named), or a mask has the wrong shape.
        """
        s_rec = student if isinstance(student, TapRecord) else TapRecord(student)
        t_rec = teacher if isinstance(teacher, TapRecord) else TapRecord(teacher)
        # A teacher cache may store a compact dtype (float16): compute in the student's.
        f_s, f_t = s_rec.value, t_rec.value.detach().to(s_rec.value.dtype)
        if f_s.shape[-1] != self.student_dim:
            raise ValueError(
                f"tap {self.name!r}: student feature {list(f_s.shape)} is not "
                f"{self.student_dim} wide"
            )
        matched = self.projector(f_s) if self.projector is not None else f_s
        if matched.shape != f_t.shape:
            how = "after projection " if self.projector is not None else ""
            raise ValueError(
                f"tap {self.name!r}: student feature {how}has shape {list(matched.shape)}, "
                f"teacher feature {list(f_t.shape)}"
            )
        keep = _combined_mask(self.name, f_t.shape[0], s_rec.mask, t_rec.mask, mask)
        if keep is not None:
            f_s, matched, f_t = f_s[keep], matched[keep], f_t[keep]
        if f_t.numel() == 0:
            return matched.sum() * 0.0
        if self.variance is None:
            return l2_feature_loss(matched, f_t).mean()
        return gaussian_feature_nll(matched, f_t, self.variance(f_s)).mean()
