"""Winner-takes-all output KD: every teacher sample trains the student mode nearest to it.

An option (``mode_matching="winner"``), not the paper's method. The method pairs student
mode ``i`` with teacher mode ``i``; here the teacher's samples are treated the way the
prediction loss treats the ground truth. Shapes: ``S`` samples, ``N`` agents, ``K``
modes, ``T`` future steps.

* Each sample ``x [T, 2]`` of teacher mode ``j`` is paired with the student mode whose
  mean is nearest to it: the smallest L2 distance summed over the agent's valid future
  steps (as :func:`~fokd_pyg.losses.min_l2_mode` picks the best mode for the ground
  truth), without gradient.
* Regression: the NLL of the sample under that student mode with the adjusted scale
  (:func:`~fokd_pyg.losses.kd_element_nll`, as :func:`~fokd_pyg.distill.output.regression_kd`),
  weighted by the teacher's mode probability ``p_j = softmax(pi_t / tau)_j`` and
  averaged over the valid steps. Since ``sum_j p_j = 1`` the value has the scale of the
  index pairing's mean.
* Classification: the cross-entropy of ``log_softmax(pi_s / tau)`` against the share of
  the teacher's probability that each student mode wins,
  ``q_k = (1 / S) sum_{s, j} p_j [winner(s, j) = k]``.

So the student may cover the teacher's distribution with its modes in any order, and
a student mode that wins no sample gets no regression gradient from output KD.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from fokd_pyg.losses import kd_element_nll, soft_target_cross_entropy

__all__ = ["winner_kd"]


def winner_kd(
    student_loc: Tensor,
    adjusted_scale: Tensor,
    student_pi: Tensor,
    samples: Tensor,
    teacher_pi: Tensor,
    valid: Tensor,
    distribution: str,
    tau: float = 0.5,
) -> tuple[Tensor, Tensor]:
    """Winner-takes-all regression and classification KD terms (module docstring).

    Args:
        student_loc: ``[N, K, T, 2]`` student means.
        adjusted_scale: ``[N, K, T, 2]`` positive adjusted scales.
        student_pi: ``[N, K]`` student mode logits.
        samples: ``[S, N, K, T, 2]`` samples of the teacher modes.
        teacher_pi: ``[N, K]`` teacher mode logits (detached here).
        valid: ``[N, T]`` bool valid future steps.
        distribution: ``"laplace"`` or ``"gaussian"``: the scoring law.
        tau: Temperature of both mode distributions.

    Returns:
        ``(reg, cls)`` scalars; zero (connected to the graph) without valid steps.
    """
    if tau <= 0:
        raise ValueError(f"tau must be positive, got {tau}")
    if (
        student_loc.dim() != 4
        or adjusted_scale.shape != student_loc.shape
        or samples.shape[1:] != student_loc.shape
    ):
        raise ValueError(
            f"student loc {list(student_loc.shape)}, adjusted scale "
            f"{list(adjusted_scale.shape)} and samples {list(samples.shape)} do not match"
        )
    num, modes, steps = student_loc.shape[:3]
    if student_pi.shape != (num, modes) or teacher_pi.shape != (num, modes):
        raise ValueError(
            f"student pi {list(student_pi.shape)} and teacher pi {list(teacher_pi.shape)} "
            f"must be [{num}, {modes}]"
        )
    if valid.shape != (num, steps):
        raise ValueError(f"valid has shape {list(valid.shape)}, expected [{num}, {steps}]")
    num_samples = samples.shape[0]
    step_weight = valid.to(student_loc.dtype)  # [N, T]

    # [S, N, K_teacher, K_student]: summed L2 over valid steps, no gradient.
    dist = torch.linalg.vector_norm(
        samples.detach().unsqueeze(3) - student_loc.detach()[None, :, None], dim=-1
    )
    winner = (dist * step_weight[None, :, None, None]).sum(-1).argmin(-1)  # [S, N, K]

    index = winner[..., None, None].expand(*winner.shape, steps, 2)
    expand = (num_samples, num, modes, steps, 2)
    loc = student_loc.unsqueeze(0).expand(expand).gather(2, index)
    scale = adjusted_scale.unsqueeze(0).expand(expand).gather(2, index)
    element = kd_element_nll(samples - loc, scale, distribution)  # [S, N, K, T, 2]

    prob = F.softmax(teacher_pi.detach().to(student_pi.dtype) / tau, dim=-1)  # [N, K]
    weight = (prob[:, :, None] * step_weight[:, None, :])[None, ..., None].expand_as(element)
    total = weight.sum()
    if total == 0:
        zero = (student_loc.sum() + adjusted_scale.sum() + student_pi.sum()) * 0.0
        return zero, zero
    reg = (element * weight).sum() / total

    won = F.one_hot(winner, modes).to(prob.dtype)  # [S, N, K_teacher, K_student]
    share = (won * prob[None, :, :, None]).sum(dim=(0, 2)) / num_samples  # [N, K]
    has_future = valid.any(dim=-1)
    cls = soft_target_cross_entropy(student_pi[has_future] / tau, share[has_future]).mean()
    return reg, cls
