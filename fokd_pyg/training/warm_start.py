"""Warm starts: a network begins from another's weights where the two agree.

A mapless student shares most of its teacher's architecture: HiVT's agent-agent
encoder, global interactor and decoder, VectorNet's agent subgraph, query / key / value
projections and decoder. :func:`warm_start` copies every ``state_dict`` entry of a
source network whose key and shape the target also has; the rest keep their fresh
initialisation. Nothing here knows a backbone: the match is by key and shape only.

Two uses: ``fokd distill --init-from-teacher`` starts the student from its teacher
(an option, not part of FOKD as published, where the student starts from scratch; it is
the "initialise from the teacher" of model compression, as DistilBERT does with its
teacher's layers), and ``fokd train --init-from CKPT`` starts any run from a trained
checkpoint (for instance a mapless model from a mapless one: the control that tells
what the teacher's weights carry beyond more training).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

__all__ = ["WarmStart", "warm_start"]


class WarmStart(NamedTuple):
    """What :func:`warm_start` did.

    Attributes:
        copied: Target ``state_dict`` keys now holding the source's values.
        fresh: Target keys the source lacks, or has with another shape (kept as built).
        copied_numel: Scalars copied.
        target_numel: Scalars of the target's ``state_dict``.
    """

    copied: list[str]
    fresh: list[str]
    copied_numel: int
    target_numel: int

    def summary(self) -> str:
        """One line: how much was copied and which tensors stayed fresh."""
        return (
            f"{len(self.copied)} tensors, {self.copied_numel:,} of {self.target_numel:,} "
            f"values; fresh: {', '.join(self.fresh) or 'none'}"
        )


def warm_start(target: nn.Module, source: nn.Module) -> WarmStart:
    """Copy into ``target`` every ``state_dict`` entry of ``source`` with the same key and
    shape (in place, without gradient).

    Raises:
        ValueError: If not a single entry matches (the two are not the same backbone).
    """
    given = source.state_dict()
    own = target.state_dict()
    copied, fresh = [], []
    copied_numel = 0
    with torch.no_grad():
        for key, value in own.items():
            other = given.get(key)
            if other is None or other.shape != value.shape:
                fresh.append(key)
                continue
            value.copy_(other.to(device=value.device, dtype=value.dtype))
            copied.append(key)
            copied_numel += value.numel()
    if not copied:
        raise ValueError(
            f"warm start: no parameter of {type(target).__name__} matches "
            f"{type(source).__name__} by name and shape"
        )
    return WarmStart(copied, fresh, copied_numel, sum(v.numel() for v in own.values()))
