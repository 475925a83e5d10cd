"""Start a student from its teacher's weights where the two networks agree.

A mapless student shares most of its teacher's architecture: HiVT's agent-agent
encoder, global interactor and decoder, VectorNet's agent subgraph, query / key / value
projections and decoder. :func:`init_from_teacher` copies every teacher parameter (and
buffer) whose name and shape the student also has; the rest (the student's proxy or
second-branch modules) keep their fresh initialisation. Nothing here knows a backbone:
the match is by ``state_dict`` key and shape only.

This is an option, not part of FOKD as published (the paper trains the student from
scratch); it is the "initialise from the teacher" of model compression (as DistilBERT
does with its teacher's layers).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

__all__ = ["TeacherInit", "init_from_teacher"]


class TeacherInit(NamedTuple):
    """What :func:`init_from_teacher` did.

    Attributes:
        copied: Student ``state_dict`` keys now holding the teacher's values.
        fresh: Student keys the teacher lacks, or has with another shape (kept as built).
        copied_numel: Scalars copied.
        student_numel: Scalars of the student's ``state_dict``.
    """

    copied: list[str]
    fresh: list[str]
    copied_numel: int
    student_numel: int


def init_from_teacher(student: nn.Module, teacher: nn.Module) -> TeacherInit:
    """Copy into ``student`` every ``state_dict`` entry of ``teacher`` with the same key
    and shape (in place, without gradient).

    Raises:
        ValueError: If not a single entry matches (the two are not the same backbone).
    """
    source = teacher.state_dict()
    target = student.state_dict()
    copied, fresh = [], []
    copied_numel = 0
    with torch.no_grad():
        for key, value in target.items():
            other = source.get(key)
            if other is None or other.shape != value.shape:
                fresh.append(key)
                continue
            value.copy_(other.to(device=value.device, dtype=value.dtype))
            copied.append(key)
            copied_numel += value.numel()
    if not copied:
        raise ValueError(
            f"init_from_teacher: no parameter of the student ({type(student).__name__}) "
            f"matches the teacher ({type(teacher).__name__}) by name and shape"
        )
    student_numel = sum(v.numel() for v in target.values())
    return TeacherInit(copied, fresh, copied_numel, student_numel)
