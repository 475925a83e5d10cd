"""The :class:`Distiller`: a frozen map-based teacher, a mapless student, one loss.

``L = L_pred + lambda_fd(epoch) * L_FKD + lambda_od(epoch) * L_OKD`` where

* ``L_pred`` is the student's prediction loss: its backbone's ``prediction_loss(out,
  batch)`` when it defines one, else :func:`fokd_pyg.losses.prediction_loss`;
* ``L_FKD`` is the *sum* over the distilled taps of each tap's feature KD loss
  (:class:`~fokd_pyg.distill.feature.FeatureDistillation`, a mean over its elements);
* ``L_OKD`` is the output KD loss, regression + mode cross-entropy
  (:class:`~fokd_pyg.distill.output.OutputDistillation`), or, for a teacher whose
  ``output_distribution`` is ``"goal_heatmap"`` (a goal-based teacher), the goal heat-map
  KD (:class:`~fokd_pyg.distill.goal_heatmap.GoalHeatmapDistillation`).

Nothing here knows a backbone: the models follow the contract of
:mod:`fokd_pyg.nn.contract` (output ``loc`` / ``scale`` ``[N, K, T, 2]`` and ``pi``
``[N, K]``, ``output_distribution``, ``distill_taps``, ``decoder_hidden_tap``,
``paper_schedules``), and every default below comes from the teacher's declaration
(from the student's when a cache replaces the teacher). The student's decoder hidden
tap is ``[N, K, D]`` (``[K, N, D]`` with ``decoder_mode_dim=0``) or ``[N, D]``. Targets
come from ``student.targets(batch)`` when the student defines it, else
:func:`fokd_pyg.losses.agent_frame_targets`.

One batch carries ``lane`` and ``proxy`` nodes: the teacher reads the lanes, the student
the proxies. The teacher is frozen (``requires_grad_(False)``), stays in eval mode
through ``distiller.train()`` and runs under ``torch.no_grad()``; or a cache supplies what
it would have produced (``teacher_outputs={"taps": {name: TapRecord}, "out": {...}}``,
as :meth:`Distiller.run_teacher` returns).

The training-only modules (projectors, variance heads, adjusted-scale head) live in
``distiller.feature_kd`` / ``distiller.output_kd``; :meth:`Distiller.export_student`
returns the bare student, whose ``state_dict`` is exactly a mapless model's.

A Distiller is a training objective (:mod:`fokd_pyg.training.objective`): ``forward(batch, epoch)``
returns named scalar losses, which the training loop averages per epoch into its log;
``predictor`` is the student.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torch_geometric.data import HeteroData

from fokd_pyg.distill.declarations import declared, distribution, require_taps
from fokd_pyg.distill.feature import FeatureDistillation
from fokd_pyg.distill.goal_heatmap import (
    GOAL_HEATMAP,
    GoalHeatmapDistillation,
    check_goal_student,
)
from fokd_pyg.distill.output import OutputDistillation
from fokd_pyg.distill.schedule import Schedule, parse_schedule
from fokd_pyg.distill.teacher_outputs import TeacherOutputs
from fokd_pyg.losses import prediction_loss, training_targets
from fokd_pyg.nn.taps import TapRecorder

__all__ = ["Distiller", "TeacherOutputs", "declared"]


class Distiller(nn.Module):
    """Teacher + student + training-only KD modules; ``forward`` returns the named losses.

    Args:
        teacher: The map-based teacher (None when a cache always supplies its outputs).
        student: The mapless student (trained).
        feature_dims: ``{tap: (student width, teacher width)}`` of the taps to distil, in
            order (:meth:`from_example` reads them from one dry forward).
        hidden_dim: Width of the student's ``decoder_hidden`` tap (output KD).
        future_steps: ``T`` (output KD).
        num_modes: ``K`` when ``decoder_hidden`` is per agent ``[N, D]``; None when per mode.
        projected_taps: Taps whose student feature goes through an MLP projector; None:
            the ``map`` tap when it is distilled (the method projects the student's map
            feature). Names given explicitly must be taps of the student (a typo is an
            error); those not distilled are ignored.
        feature_kd: Use the feature KD term.
        output_kd: Use the output KD term.
        variational: Gaussian-NLL feature KD with variance heads (False: plain L2).
        lambda_fd: Weight schedule of ``L_FKD`` (a :class:`Schedule`, a number or a spec);
            None: the teacher's ``paper_schedules[0]``.
        lambda_od: Weight schedule of ``L_OKD``; None: the teacher's ``paper_schedules[1]``.
        num_samples: Teacher samples per mode and step for output KD.
        tau: Temperature of the mode cross-entropy.
        mode_kd: Include the mode cross-entropy in output KD (False: regression only).
        mode_matching: Output KD's pairing of modes, ``"index"`` (the method) or
            ``"trajectory"`` (see :func:`~fokd_pyg.distill.mode_matching.match_teacher_modes`)
            or ``"winner"`` (see :func:`~fokd_pyg.distill.winner.winner_kd`).
        decoder_mode_dim: Mode axis of a per-mode ``decoder_hidden`` (1 or 0).
        hidden_tap: Name of the student tap feeding the adjusted-scale head (None: the
            student's ``decoder_hidden_tap``).
        teacher_distribution: Law of the teacher's modes when ``teacher`` is None.
        deterministic_teacher: The teacher predicts points, so output KD scores its
            trajectories instead of samples (None: the teacher's ``deterministic_output``
            declaration, False without one).
        targets: ``batch -> (y [N, T, 2], valid [N, T])``; see the module docstring.
        projector_dim: Hidden width of the projectors.
        init_variance: Initial ``d^2`` of the variance heads.
        init_scale: Initial adjusted scale.
        goal_top_n: Teacher goals per agent that goal heat-map KD reads (goal-based
            teachers only).
    """

    def __init__(
        self,
        teacher: nn.Module | None,
        student: nn.Module,
        feature_dims: Mapping[str, tuple[int, int]],
        *,
        hidden_dim: int | None = None,
        future_steps: int | None = None,
        num_modes: int | None = None,
        projected_taps: Sequence[str] | None = None,
        feature_kd: bool = True,
        output_kd: bool = True,
        variational: bool = True,
        lambda_fd: Schedule | str | float | None = None,
        lambda_od: Schedule | str | float | None = None,
        num_samples: int = 1,
        tau: float = 0.5,
        mode_kd: bool = True,
        mode_matching: str = "index",
        decoder_mode_dim: int = 1,
        hidden_tap: str | None = None,
        teacher_distribution: str | None = None,
        deterministic_teacher: bool | None = None,
        targets: Callable[[Any], tuple[Tensor, Tensor]] | None = None,
        projector_dim: int | None = None,
        init_variance: float = 1.0,
        init_scale: float = 1.0,
        goal_top_n: int = 100,
    ) -> None:
        super().__init__()
        self.student = student
        self.teacher = teacher
        self.feature_taps: tuple[str, ...] = tuple(feature_dims) if feature_kd else ()
        self.hidden_tap: str = hidden_tap or declared(student, "decoder_hidden_tap", "student")
        self.use_output_kd = output_kd
        reference, role = (teacher, "teacher") if teacher is not None else (student, "student")
        paper_fd, paper_od = declared(reference, "paper_schedules", role)
        self.lambda_fd = parse_schedule(paper_fd if lambda_fd is None else lambda_fd)
        self.lambda_od = parse_schedule(paper_od if lambda_od is None else lambda_od)
        self.student_distribution = distribution(student, "student")
        if deterministic_teacher is None:
            deterministic_teacher = bool(getattr(teacher, "deterministic_output", False))
        self.deterministic_teacher = deterministic_teacher
        if teacher is not None:
            self.teacher_distribution = distribution(teacher, "teacher")
            teacher.requires_grad_(False)
            teacher.eval()
            require_taps(teacher, "teacher", self.feature_taps)
        elif teacher_distribution is None:
            raise ValueError("without a teacher, give teacher_distribution")
        else:
            self.teacher_distribution = teacher_distribution
        require_taps(
            student, "student", self.feature_taps + ((self.hidden_tap,) if output_kd else ())
        )
        if projected_taps is None:
            projected_taps = ("map",)
        else:  # a projected tap that is not distilled is ignored, one the student lacks a typo
            require_taps(student, "student", [n for n in projected_taps if n not in feature_dims])

        self.feature_kd = nn.ModuleDict(
            {
                name: FeatureDistillation(
                    name,
                    int(feature_dims[name][0]),
                    int(feature_dims[name][1]),
                    project=name in projected_taps,
                    variational=variational,
                    hidden_dim=projector_dim,
                    init_variance=init_variance,
                )
                for name in self.feature_taps
            }
        )
        self.output_kd: OutputDistillation | GoalHeatmapDistillation | None = None
        if output_kd and self.teacher_distribution == GOAL_HEATMAP:
            self.output_kd = GoalHeatmapDistillation(
                goal_top_n,
                self.student_distribution,
                type(teacher).__name__ if teacher is not None else "teacher",
                type(student).__name__,
            )
        elif output_kd:
            if hidden_dim is None or future_steps is None:
                raise ValueError(
                    "output KD needs hidden_dim and future_steps (or use from_example)"
                )
            self.output_kd = OutputDistillation(
                hidden_dim,
                future_steps,
                num_modes,
                self.teacher_distribution,
                self.student_distribution,
                num_samples,
                tau,
                decoder_mode_dim,
                init_scale,
                mode_kd,
                mode_matching,
                teacher_means=self.deterministic_teacher,
            )
        self._targets = targets

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_example(
        cls,
        teacher: nn.Module,
        student: nn.Module,
        batch: HeteroData,
        feature_taps: Sequence[str] | None = None,
        **kwargs: Any,
    ) -> Distiller:
        """Build with the tap widths read from one dry forward of both models on ``batch``.

        ``feature_taps`` None distils the teacher's ``distill_taps``. ``kwargs`` go to the
        constructor (``feature_dims``, ``hidden_dim``, ``future_steps`` and ``num_modes``
        are inferred).
        """
        output_kd = kwargs.get("output_kd", True)
        if kwargs.get("hidden_tap") is None:
            kwargs["hidden_tap"] = declared(student, "decoder_hidden_tap", "student")
        hidden_tap = kwargs["hidden_tap"]
        if feature_taps is None:
            feature_taps = declared(teacher, "distill_taps", "teacher")
        names = list(feature_taps) if kwargs.get("feature_kd", True) else []
        require_taps(teacher, "teacher", names)
        require_taps(student, "student", names + ([hidden_tap] if output_kd else []))
        was_training = student.training
        student.eval()
        teacher.eval()
        with torch.no_grad():
            with TapRecorder(teacher, names, detach=True) as t_taps:
                teacher(batch)
            with TapRecorder(
                student, names + ([hidden_tap] if output_kd else []), detach=True
            ) as s_taps:
                s_out = student(batch)
        student.train(was_training)
        if output_kd and distribution(teacher, "teacher") == GOAL_HEATMAP:
            check_goal_student(teacher, student, s_out)
        for role, taps, model in (("teacher", t_taps, teacher), ("student", s_taps, student)):
            for name in names:
                if name not in taps:
                    raise KeyError(
                        f"tap {name!r} of the {role} ({type(model).__name__}) did not fire"
                    )
        dims = {n: (int(s_taps[n].value.shape[-1]), int(t_taps[n].value.shape[-1])) for n in names}
        if output_kd:
            if hidden_tap not in s_taps:
                raise KeyError(f"tap {hidden_tap!r} of the student did not fire")
            hidden = s_taps[hidden_tap].value
            kwargs.setdefault("hidden_dim", int(hidden.shape[-1]))
            kwargs.setdefault("future_steps", int(s_out["loc"].shape[2]))
            if hidden.dim() == 2:
                kwargs.setdefault("num_modes", int(s_out["loc"].shape[1]))
        return cls(teacher, student, dims, **kwargs)

    # ------------------------------------------------------------------ modes and params
    def train(self, mode: bool = True) -> Distiller:
        """Set the student and KD heads to ``mode``; the teacher always stays in eval."""
        super().train(mode)
        if self.teacher is not None:
            self.teacher.eval()
        return self

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        """The student's and the KD heads' parameters (never the teacher's)."""
        yield from self.student.parameters()
        yield from self.feature_kd.parameters()
        if self.output_kd is not None:
            yield from self.output_kd.parameters()

    @property
    def predictor(self) -> nn.Module:
        """The network that is evaluated and exported: the student (objective protocol)."""
        return self.student

    def export_student(self, copy_module: bool = True) -> nn.Module:
        """The student alone (a deep copy by default): a plain mapless network."""
        return copy.deepcopy(self.student) if copy_module else self.student

    # ------------------------------------------------------------------ forward
    def targets(self, batch: HeteroData) -> tuple[Tensor, Tensor]:
        """``(y [N, T, 2], valid [N, T])`` of ``batch`` in the agents' frames."""
        if self._targets is not None:
            return self._targets(batch)
        return training_targets(self.student, batch)

    def run_teacher(self, batch: HeteroData) -> TeacherOutputs:
        """The teacher's taps and outputs on ``batch`` (eval mode, no grad, detached)."""
        if self.teacher is None:
            raise RuntimeError("this Distiller has no teacher: pass teacher_outputs")
        self.teacher.eval()
        with torch.no_grad(), TapRecorder(self.teacher, list(self.feature_taps), True) as taps:
            out = self.teacher(batch)
        missing = [n for n in self.feature_taps if n not in taps]
        if missing:
            raise KeyError(
                f"taps {missing} of the teacher ({type(self.teacher).__name__}) did not fire"
            )
        return {"taps": dict(taps), "out": {k: v.detach() for k, v in out.items()}}

    def _check_teacher_outputs(self, teacher: TeacherOutputs) -> None:
        if "taps" not in teacher or "out" not in teacher:
            raise KeyError("teacher_outputs must be {'taps': {...}, 'out': {...}}")
        for name in self.feature_taps:
            if name not in teacher["taps"]:
                raise KeyError(f"tap {name!r} is missing from the teacher outputs")
        if self.output_kd is not None:
            for key in getattr(self.output_kd, "teacher_keys", ("loc", "scale", "pi")):
                if key not in teacher["out"]:
                    raise KeyError(f"teacher output {key!r} is missing (output KD needs it)")

    def forward(
        self,
        batch: HeteroData,
        epoch: int = 0,
        teacher_outputs: TeacherOutputs | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """All losses of one batch, scalars.

        Args:
            batch: One batch with the teacher's and the student's inputs.
            epoch: 0-based epoch (picks ``lambda_fd`` and ``lambda_od``).
            teacher_outputs: Cached teacher taps and outputs; the teacher runs otherwise.
            generator: Random generator for the output-KD teacher samples.

        Returns:
            ``loss`` (what to back-propagate), ``pred`` (``pred/reg``, ``pred/cls``),
            ``fkd`` and ``fkd/<tap>``, ``okd`` (``okd/reg``, ``okd/cls``; for a goal
            heat-map teacher also ``okd/agents_without_goals``, a count), and the weights
            ``lambda_fd``/``lambda_od`` used.
        """
        teacher = self.run_teacher(batch) if teacher_outputs is None else teacher_outputs
        self._check_teacher_outputs(teacher)
        names = list(self.feature_taps)
        if self.output_kd is not None:
            names.append(self.hidden_tap)
        with TapRecorder(self.student, names) as s_taps:
            s_out = self.student(batch)
        missing = [n for n in names if n not in s_taps]
        if missing:
            raise KeyError(
                f"taps {missing} of the student ({type(self.student).__name__}) did not fire"
            )

        y, valid = self.targets(batch)
        own_loss = getattr(self.student, "prediction_loss", None)
        if own_loss is not None and self._targets is None:  # the backbone's own L_pred
            pred = dict(own_loss(s_out, batch))
        else:
            pred = prediction_loss(s_out, y, valid, self.student_distribution)
        zero = pred["loss"].new_zeros(())
        losses: dict[str, Tensor] = {
            "pred": pred["loss"],
            "pred/reg": pred["reg"],
            "pred/cls": pred["cls"],
        }
        fkd = zero
        for name, module in self.feature_kd.items():
            tap_loss = module(s_taps[name], teacher["taps"][name])
            losses[f"fkd/{name}"] = tap_loss
            fkd = fkd + tap_loss
        okd = zero
        if self.output_kd is not None:
            parts = self.output_kd(s_out, teacher["out"], s_taps[self.hidden_tap], valid, generator)
            losses["okd/reg"], losses["okd/cls"] = parts["reg"], parts["cls"]
            if "agents_without_goals" in parts:  # goal heat maps: a count, logged
                losses["okd/agents_without_goals"] = parts["agents_without_goals"]
            okd = parts["loss"]
        w_fd, w_od = self.lambda_fd(epoch), self.lambda_od(epoch)
        losses.update(
            fkd=fkd,
            okd=okd,
            lambda_fd=zero + w_fd,
            lambda_od=zero + w_od,
            loss=pred["loss"] + w_fd * fkd + w_od * okd,
        )
        return losses
