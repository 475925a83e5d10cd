"""Output distillation: every student mode against the same teacher mode.

Shapes: ``N`` agents, ``K`` modes, ``T`` future steps, ``S`` samples. Outputs follow the
model protocol (``loc``/``scale`` ``[N, K, T, 2]``, ``pi`` ``[N, K]``).

Regression term. ``S`` samples are drawn from the teacher's mode ``i`` by
reparameterisation, ``x = mu_t + b_t * eps`` with ``eps`` standard Laplace or standard
normal noise and the teacher detached (no gradient reaches it). Each sample is scored
under the student's mode ``i`` mean ``mu_s`` with a training-only *adjusted* scale
``s = sigma'`` ``[N, K, T, 2]`` from :class:`AdjustedScaleHead` on the student's
``decoder_hidden`` tap, per element:

* Laplace: ``log s + |x - mu_s| / s``;
* Gaussian: ``0.5 log s^2 + (x - mu_s)^2 / (2 s^2)``.

(The method's expressions: the NLLs without their constants ``log 2`` and
``0.5 log 2 pi``, which change no gradient.) The term is the mean over samples, modes,
coordinates and the valid future steps of all agents (``valid [N, T]``).

A teacher that predicts points (``teacher_means=True``; a backbone declares it with
``deterministic_output = True``) is not sampled: its trajectories themselves are the one
"sample" of each mode (``S = 1``, the teacher's scale unused), scored the same way.

Classification term. ``CE(softmax(pi_t / tau), log_softmax(pi_s / tau))`` with
``tau = 0.5``, averaged over the agents with at least one valid future step (the same
agents the prediction loss trains). No ``tau^2`` factor. ``mode_kd=False`` drops it
(an ablation: the regression term alone).

Mode pairing. The method pairs student mode ``i`` with teacher mode ``i``
(``mode_matching="index"``, the default). ``mode_matching="trajectory"`` (an option,
not the paper's) pairs them one-to-one by distance instead: per agent, the permutation
of the teacher modes that minimises the summed mean L2 distance over the valid future
steps between each student mode and its teacher mode (:func:`match_teacher_modes`), so
output KD pulls every student mode toward the nearest free teacher mode rather than
toward the teacher's mode of the same index. ``mode_matching="winner"`` (an option too)
pairs every teacher *sample* with its nearest student mode, winner-takes-all, as the
prediction loss pairs the ground truth (:func:`~fokd_pyg.distill.winner.winner_kd`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fokd_pyg.distill.mode_matching import match_teacher_modes
from fokd_pyg.distill.winner import winner_kd
from fokd_pyg.losses import DISTRIBUTIONS, kd_element_nll
from fokd_pyg.nn.taps import TapRecord

__all__ = [
    "MODE_MATCHINGS",
    "AdjustedScaleHead",
    "OutputDistillation",
    "match_teacher_modes",
    "mode_kd",
    "regression_kd",
    "sample_teacher",
    "standard_noise",
]


def _check_distribution(distribution: str) -> str:
    if distribution not in DISTRIBUTIONS:
        raise ValueError(
            f"output KD knows the distributions {DISTRIBUTIONS}, not {distribution!r} (a "
            "goal-heat-map teacher is distilled by fokd_pyg.distill.goal_heatmap)"
        )
    return distribution


#: How output KD pairs student and teacher modes (module docstring).
MODE_MATCHINGS = ("index", "trajectory", "winner")


def standard_noise(
    shape: tuple[int, ...],
    distribution: str,
    like: Tensor,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Standard Laplace (``b = 1``) or normal noise of ``shape``, dtype/device of ``like``."""
    _check_distribution(distribution)
    if distribution == "gaussian":
        return torch.randn(shape, generator=generator, dtype=like.dtype, device=like.device)
    # Inverse CDF of the standard Laplace: -sign(u) log(1 - 2|u|), u ~ U(-1/2, 1/2).
    u = torch.rand(shape, generator=generator, dtype=like.dtype, device=like.device) - 0.5
    tiny = torch.finfo(like.dtype).tiny
    return -torch.sign(u) * torch.log((1.0 - 2.0 * u.abs()).clamp(min=tiny))


def sample_teacher(
    loc: Tensor,
    scale: Tensor,
    distribution: str,
    num_samples: int = 1,
    generator: torch.Generator | None = None,
    noise: Tensor | None = None,
) -> Tensor:
    """Reparameterised samples ``mu_t + b_t * eps`` of the (detached) teacher modes.

    Args:
        loc: ``[N, K, T, 2]`` teacher locations.
        scale: ``[N, K, T, 2]`` teacher scales.
        distribution: ``"laplace"`` or ``"gaussian"``: the noise law.
        num_samples: ``S``.
        generator: Random generator for the noise.
        noise: Or the standard noise itself, ``[S, N, K, T, 2]`` (for tests).

    Returns:
        ``[S, N, K, T, 2]``, without gradient.
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    loc, scale = loc.detach(), scale.detach()
    if noise is None:
        noise = standard_noise((num_samples, *loc.shape), distribution, loc, generator)
    elif noise.shape[1:] != loc.shape:
        raise ValueError(f"noise has shape {list(noise.shape)}, expected [S, *{list(loc.shape)}]")
    return loc.unsqueeze(0) + scale.unsqueeze(0) * noise


def regression_kd(
    student_loc: Tensor, adjusted_scale: Tensor, samples: Tensor, valid: Tensor, distribution: str
) -> Tensor:
    """Mean NLL of teacher samples under the student modes (module docstring).

    Args:
        student_loc: ``[N, K, T, 2]`` student means.
        adjusted_scale: ``[N, K, T, 2]`` positive adjusted scales ``sigma'``.
        samples: ``[S, N, K, T, 2]`` teacher samples.
        valid: ``[N, T]`` bool, steps that count.
        distribution: ``"laplace"`` or ``"gaussian"``: the scoring law.

    Returns:
        Scalar; zero (connected to the graph) when no step is valid.
    """
    _check_distribution(distribution)
    if adjusted_scale.shape != student_loc.shape or samples.shape[1:] != student_loc.shape:
        raise ValueError(
            f"student loc {list(student_loc.shape)}, adjusted scale "
            f"{list(adjusted_scale.shape)} and samples {list(samples.shape)} do not match"
        )
    if valid.shape != (student_loc.shape[0], student_loc.shape[2]):
        raise ValueError(f"valid has shape {list(valid.shape)} for loc {list(student_loc.shape)}")
    element = kd_element_nll(
        samples - student_loc.unsqueeze(0), adjusted_scale.unsqueeze(0), distribution
    )
    weight = valid[None, :, None, :, None].to(element.dtype).expand_as(element)
    count = weight.sum()
    if count == 0:
        return (student_loc.sum() + adjusted_scale.sum()) * 0.0
    return (element * weight).sum() / count


def mode_kd(
    student_pi: Tensor, teacher_pi: Tensor, tau: float = 0.5, mask: Tensor | None = None
) -> Tensor:
    """``CE(softmax(pi_t / tau), log_softmax(pi_s / tau))`` averaged over the rows of ``mask``.

    Args:
        student_pi: ``[N, K]`` student logits.
        teacher_pi: ``[N, K]`` teacher logits (detached).
        tau: Temperature.
        mask: ``[N]`` bool rows that count (all when None).
    """
    if tau <= 0:
        raise ValueError(f"tau must be positive, got {tau}")
    if student_pi.shape != teacher_pi.shape:
        raise ValueError(f"student pi {list(student_pi.shape)} vs teacher {list(teacher_pi.shape)}")
    target = F.softmax(teacher_pi.detach() / tau, dim=-1)
    ce = -(target * F.log_softmax(student_pi / tau, dim=-1)).sum(dim=-1)
    if mask is not None:
        ce = ce[mask]
    return ce.mean() if ce.numel() else student_pi.sum() * 0.0


class AdjustedScaleHead(nn.Module):
    """Training-only head: ``decoder_hidden`` -> positive adjusted scale ``[N, K, T, 2]``.

    ``scale = softplus(W h + b) + min_scale``, starting at ``W = 0`` and
    ``scale = init_scale`` everywhere.

    Args:
        hidden_dim: Width ``D`` of the student's ``decoder_hidden`` tap.
        future_steps: ``T``.
        num_modes: ``K`` when the tap is per agent (``[N, D]``: the head emits all modes);
            None when it is per mode (``[N, K, D]`` or ``[K, N, D]``).
        init_scale: Initial scale (metres).
        min_scale: Floor of the scale.
    """

    def __init__(
        self,
        hidden_dim: int,
        future_steps: int,
        num_modes: int | None = None,
        init_scale: float = 1.0,
        min_scale: float = 1e-3,
    ) -> None:
        super().__init__()
        if not init_scale > min_scale > 0:
            raise ValueError(f"need init_scale > min_scale > 0, got {init_scale}, {min_scale}")
        self.hidden_dim, self.future_steps, self.num_modes = hidden_dim, future_steps, num_modes
        self.min_scale = min_scale
        self.linear = nn.Linear(hidden_dim, (num_modes or 1) * future_steps * 2)
        with torch.no_grad():
            self.linear.weight.zero_()
            v = init_scale - min_scale
            self.linear.bias.fill_(v + math.log(-math.expm1(-v)))

    def forward(self, hidden: Tensor, mode_dim: int = 1) -> Tensor:
        """Adjusted scale ``[N, K, T, 2]``.

        Args:
            hidden: ``[N, K, D]`` (``mode_dim=1``), ``[K, N, D]`` (``mode_dim=0``), or
                ``[N, D]`` for a per-agent head.
            mode_dim: Mode axis of a per-mode ``hidden``.
        """
        if hidden.shape[-1] != self.hidden_dim:
            raise ValueError(
                f"decoder_hidden has shape {list(hidden.shape)}, expected width {self.hidden_dim}"
            )
        if self.num_modes is None:
            if hidden.dim() != 3:
                raise ValueError(f"decoder_hidden must be [N, K, D], got {list(hidden.shape)}")
            if mode_dim == 0:
                hidden = hidden.transpose(0, 1)
            elif mode_dim != 1:
                raise ValueError(f"mode_dim must be 0 or 1, got {mode_dim}")
            shape = (*hidden.shape[:2], self.future_steps, 2)
        else:
            if hidden.dim() != 2:
                raise ValueError(f"decoder_hidden must be [N, D], got {list(hidden.shape)}")
            shape = (hidden.shape[0], self.num_modes, self.future_steps, 2)
        return (F.softplus(self.linear(hidden)) + self.min_scale).reshape(shape)


class OutputDistillation(nn.Module):
    """Output KD loss with its training-only :class:`AdjustedScaleHead`.

    Args:
        hidden_dim: Width of the student's ``decoder_hidden`` tap.
        future_steps: ``T``.
        num_modes: ``K`` for a per-agent ``[N, D]`` hidden tap, None for a per-mode one.
        teacher_distribution: Law of the teacher's modes (what samples are drawn from).
        student_distribution: Law the samples are scored under (the student's).
        num_samples: ``S`` samples per teacher mode and step.
        tau: Temperature of the mode-logit cross-entropy.
        mode_dim: Where the mode axis of a per-mode hidden tap is (1: ``[N, K, D]``,
            0: ``[K, N, D]``).
        init_scale: Initial adjusted scale.
        mode_kd: Add the mode-logit cross-entropy (False: ``cls`` is zero, the loss is
            the regression term alone).
        mode_matching: ``"index"`` (mode ``i`` with mode ``i``, the method),
            ``"trajectory"`` (:func:`match_teacher_modes`) or ``"winner"`` (every teacher
            sample with its nearest student mode, :func:`~fokd_pyg.distill.winner.winner_kd`).
        teacher_means: The teacher predicts points: score its trajectories themselves
            (one per mode; ``num_samples`` and the teacher's scale unused).
    """

    def __init__(
        self,
        hidden_dim: int,
        future_steps: int,
        num_modes: int | None = None,
        teacher_distribution: str = "laplace",
        student_distribution: str = "laplace",
        num_samples: int = 1,
        tau: float = 0.5,
        mode_dim: int = 1,
        init_scale: float = 1.0,
        mode_kd: bool = True,
        mode_matching: str = "index",
        teacher_means: bool = False,
    ) -> None:
        super().__init__()
        if mode_matching not in MODE_MATCHINGS:
            raise ValueError(
                f"mode_matching must be one of {MODE_MATCHINGS}, got {mode_matching!r}"
            )
        if num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}")
        if tau <= 0:
            raise ValueError(f"tau must be positive, got {tau}")
        self.teacher_distribution = _check_distribution(teacher_distribution)
        self.student_distribution = _check_distribution(student_distribution)
        self.num_samples, self.tau, self.mode_dim = num_samples, tau, mode_dim
        self.mode_kd, self.mode_matching = mode_kd, mode_matching
        self.teacher_means = teacher_means
        self.scale_head = AdjustedScaleHead(hidden_dim, future_steps, num_modes, init_scale)

    def forward(
        self,
        student_out: dict[str, Tensor],
        teacher_out: dict[str, Tensor],
        hidden: TapRecord | Tensor,
        valid: Tensor,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """``{"reg", "cls", "loss"}`` scalars for one batch.

        Args:
            student_out: Student output (``loc``, ``pi``).
            teacher_out: Teacher output (``loc``, ``scale``, ``pi``), detached here.
            hidden: The student's ``decoder_hidden`` feature.
            valid: ``[N, T]`` bool valid future steps.
            generator: Random generator for the teacher samples.
        """
        value = hidden.value if isinstance(hidden, TapRecord) else hidden
        # A teacher cache may store a compact dtype (float16): compute in the student's.
        dtype = student_out["loc"].dtype
        keys = ("loc", "pi") if self.teacher_means else ("loc", "scale", "pi")
        teacher_out = {k: teacher_out[k].detach().to(dtype) for k in keys}
        for key in ("loc", "pi"):
            if student_out[key].shape != teacher_out[key].shape:
                raise ValueError(
                    f"student {key} {list(student_out[key].shape)} vs teacher "
                    f"{list(teacher_out[key].shape)}: output KD needs the same agents, "
                    "modes and steps"
                )
        if self.mode_matching == "trajectory":
            perm = match_teacher_modes(student_out["loc"], teacher_out["loc"], valid)
            teacher_out = {
                "pi": teacher_out["pi"].gather(1, perm),
                **{
                    k: teacher_out[k].gather(1, perm[:, :, None, None].expand_as(teacher_out[k]))
                    for k in keys
                    if k != "pi"
                },
            }
        scale = self.scale_head(value, self.mode_dim)
        if scale.shape != student_out["loc"].shape:
            raise ValueError(
                f"adjusted scale {list(scale.shape)} does not match student loc "
                f"{list(student_out['loc'].shape)}"
            )
        if self.teacher_means:
            samples = teacher_out["loc"].unsqueeze(0)  # [1, N, K, T, 2]
        else:
            samples = sample_teacher(
                teacher_out["loc"],
                teacher_out["scale"],
                self.teacher_distribution,
                self.num_samples,
                generator,
            )
        if self.mode_matching == "winner":
            reg, cls = winner_kd(
                student_out["loc"],
                scale,
                student_out["pi"],
                samples,
                teacher_out["pi"],
                valid,
                self.student_distribution,
                self.tau,
            )
            cls = cls if self.mode_kd else reg.new_zeros(())
            return {"reg": reg, "cls": cls, "loss": reg + cls}
        reg = regression_kd(student_out["loc"], scale, samples, valid, self.student_distribution)
        if self.mode_kd:
            cls = mode_kd(student_out["pi"], teacher_out["pi"], self.tau, valid.any(dim=-1))
        else:
            cls = reg.new_zeros(())
        return {"reg": reg, "cls": cls, "loss": reg + cls}
