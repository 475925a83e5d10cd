"""Tests for fokd_pyg/distill/teacher_outputs.py: the record a teacher (live or cached)
gives the distillation losses."""

from __future__ import annotations

import typing

from fokd_pyg.distill import TeacherOutputs
from fokd_pyg.distill.teacher_outputs import TeacherOutputs as Defined


def test_teacher_outputs_hold_the_taps_and_the_output() -> None:
    assert TeacherOutputs is Defined  # one record, exported by the package
    hints = typing.get_type_hints(Defined)
    assert set(hints) == {"taps", "out"}
    assert TeacherOutputs.__required_keys__ == frozenset({"taps", "out"})
