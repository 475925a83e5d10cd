"""Distillation from a map-based teacher into a mapless student (FOKD).

* :mod:`~fokd_pyg.distill.feature`: variational feature KD per named tap;
* :mod:`~fokd_pyg.distill.output`: output KD, every student mode against the teacher's;
* :mod:`~fokd_pyg.distill.schedule`: epoch schedules of ``lambda_fd`` / ``lambda_od``;
* :mod:`~fokd_pyg.distill.distiller`: the :class:`Distiller` tying them to two models;
* :mod:`~fokd_pyg.distill.teacher_cache`: the teacher's taps and outputs computed once;
* :mod:`~fokd_pyg.distill.run`: ``fokd distill`` (teacher checkpoint -> trained student).
"""

from __future__ import annotations

from fokd_pyg.distill.distiller import Distiller, TeacherOutputs
from fokd_pyg.distill.feature import FeatureDistillation, Projector, VarianceHead
from fokd_pyg.distill.output import AdjustedScaleHead, OutputDistillation
from fokd_pyg.distill.schedule import Constant, Schedule, StepDecay, parse_schedule

__all__ = [
    "AdjustedScaleHead",
    "Constant",
    "Distiller",
    "FeatureDistillation",
    "OutputDistillation",
    "Projector",
    "Schedule",
    "StepDecay",
    "TeacherOutputs",
    "VarianceHead",
    "parse_schedule",
]
