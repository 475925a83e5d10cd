"""What a teacher gives the distillation losses of one batch."""

from __future__ import annotations

from typing import TypedDict

from torch import Tensor

from fokd_pyg.nn.taps import TapRecord

__all__ = ["TeacherOutputs"]


class TeacherOutputs(TypedDict):
    """What the teacher gives the losses of one batch (live, or from the teacher cache).

    * ``taps``: tap name -> the teacher's :class:`~fokd_pyg.nn.taps.TapRecord` ``[N, D]``;
    * ``out``: its output (``loc`` / ``scale`` ``[N, K, T, 2]``, ``pi [N, K]``; a
      goal-based teacher adds its goals).
    """

    taps: dict[str, TapRecord]
    out: dict[str, Tensor]
