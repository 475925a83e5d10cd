"""Epoch schedules for the distillation weights ``lambda_fd`` and ``lambda_od``.

Epochs are 0-based. A milestone ``m`` means "the value changes *at* epoch index ``m``":
epochs ``0 .. m-1`` (the first ``m`` epochs) use the old value, epoch ``m`` onwards the
new one. So the paper's "10 -> 0.1 after epoch 10" is ``StepDecay(10, [10], values=[0.1])``:
epochs 0-9 use 10, epoch 10 uses 0.1.

Spec strings (for the command line, and what :meth:`Schedule.spec` writes back):

* ``"10"``: constant 10;
* ``"10,0.1@10"``: 10, then 0.1 from epoch 10 on;
* ``"1,0.1@10,0.01@20,0.001@40"``: several steps (milestones strictly increasing);
* ``"10@0,0.1@10"``: the first value may carry an explicit ``@0``.

Each backbone declares the paper's schedules for it as such specs
(``paper_schedules``, :mod:`fokd_pyg.nn.contract`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

__all__ = [
    "Constant",
    "Schedule",
    "StepDecay",
    "parse_schedule",
]


@runtime_checkable
class Schedule(Protocol):
    """A weight as a function of the 0-based epoch."""

    def __call__(self, epoch: int) -> float: ...

    def spec(self) -> str:
        """The spec string :func:`parse_schedule` turns back into this schedule."""
        ...


def _check_epoch(epoch: int) -> int:
    if isinstance(epoch, bool) or int(epoch) != epoch or epoch < 0:
        raise ValueError(f"epoch must be a non-negative integer, got {epoch!r}")
    return int(epoch)


def _check_value(value: float, what: str) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{what} must be finite and >= 0, got {value}")
    return value


def _fmt(value: float) -> str:
    return repr(float(value)).removesuffix(".0")


class Constant:
    """The same weight at every epoch (the sensitivity study's fixed lambdas)."""

    def __init__(self, value: float) -> None:
        self.value = _check_value(value, "schedule value")

    def __call__(self, epoch: int) -> float:
        _check_epoch(epoch)
        return self.value

    def spec(self) -> str:
        return _fmt(self.value)

    def __repr__(self) -> str:
        return f"Constant({self.value!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Constant) and other.value == self.value

    def __hash__(self) -> int:
        return hash(("Constant", self.value))


class StepDecay:
    """Piecewise-constant weight that changes at milestone epochs.

    Args:
        initial: Value for epochs ``0 .. milestones[0] - 1``.
        milestones: Strictly increasing epoch indices (>= 1) at which the value changes.
        factor: Multiply the value by this at every milestone (``0.1`` = divide by 10).
        values: Or the explicit value from each milestone on (one per milestone).
            Give exactly one of ``factor`` and ``values``.
    """

    def __init__(
        self,
        initial: float,
        milestones: Sequence[int],
        factor: float | None = None,
        values: Sequence[float] | None = None,
    ) -> None:
        self.initial = _check_value(initial, "initial value")
        steps = [int(m) for m in milestones]
        if any(int(m) != m for m in milestones):
            raise ValueError(f"milestones must be integers, got {list(milestones)}")
        if any(m < 1 for m in steps) or any(b <= a for a, b in zip(steps, steps[1:])):
            raise ValueError(f"milestones must be strictly increasing epochs >= 1, got {steps}")
        if (factor is None) == (values is None):
            raise ValueError("give exactly one of factor and values")
        if values is None:
            factor = _check_value(factor, "factor")  # type: ignore[arg-type]
            # Rounded to 12 significant digits: 1 * 0.1**2 reads 0.01, not 0.010000000000000002.
            after = [float(f"{self.initial * factor ** (i + 1):.12g}") for i in range(len(steps))]
        else:
            after = [_check_value(v, "schedule value") for v in values]
            if len(after) != len(steps):
                raise ValueError(f"{len(after)} values for {len(steps)} milestones {steps}")
        self.milestones: tuple[int, ...] = tuple(steps)
        self.values: tuple[float, ...] = (self.initial, *after)

    def __call__(self, epoch: int) -> float:
        return self.values[bisect.bisect_right(self.milestones, _check_epoch(epoch))]

    def spec(self) -> str:
        parts = [_fmt(self.initial)]
        parts += [f"{_fmt(v)}@{m}" for v, m in zip(self.values[1:], self.milestones)]
        return ",".join(parts)

    def __repr__(self) -> str:
        return (
            f"StepDecay({self.initial!r}, {list(self.milestones)}, values={list(self.values[1:])})"
        )

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, StepDecay)
            and other.milestones == self.milestones
            and other.values == self.values
        )

    def __hash__(self) -> int:
        return hash(("StepDecay", self.milestones, self.values))


def _number(text: str, spec: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"bad schedule {spec!r}: {text!r} is not a number") from None


def parse_schedule(spec: str | float | Schedule) -> Schedule:
    """A schedule from a spec string (module docstring), a number, a schedule or a callable.

    Raises:
        ValueError: naming the spec and the offending part.
    """
    if isinstance(spec, Schedule):
        return spec
    if callable(spec):  # any ``epoch -> float`` is used as it is
        return spec  # type: ignore[return-value]
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return Constant(spec)
    text = str(spec).strip()
    parts = [p.strip() for p in text.split(",")]
    if not text or any(not p for p in parts):
        raise ValueError(f"bad schedule {spec!r}: empty part (expected e.g. '10,0.1@10')")
    first, _, start = parts[0].partition("@")
    if start and _number(start, text) != 0:
        raise ValueError(f"bad schedule {spec!r}: the first value must start at epoch 0")
    initial = _number(first, text)
    if len(parts) == 1:
        return Constant(initial)
    values: list[float] = []
    milestones: list[int] = []
    for part in parts[1:]:
        value, sep, epoch = part.partition("@")
        if not sep:
            raise ValueError(f"bad schedule {spec!r}: {part!r} lacks '@EPOCH'")
        e = _number(epoch, text)
        if e != int(e):
            raise ValueError(f"bad schedule {spec!r}: epoch {epoch!r} is not an integer")
        values.append(_number(value, text))
        milestones.append(int(e))
    try:
        return StepDecay(initial, milestones, values=values)
    except ValueError as err:
        raise ValueError(f"bad schedule {spec!r}: {err}") from None
