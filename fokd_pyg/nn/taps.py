"""Named feature taps: where distillation reads a backbone's features.

A backbone places ``Tap("agent")`` (an identity) wherever a named feature exists and
calls it as ``x = self.tap_agent(x, mask)``. :class:`TapRecorder` attaches forward hooks
to every tap of a model for the duration of a ``with`` block and collects
``{name: TapRecord(value, mask)}``. Without a recorder a tap returns its input
unchanged and adds no autograd node.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

__all__ = ["Tap", "TapRecord", "TapRecorder", "find_taps"]


class Tap(nn.Module):
    """Identity module marking the named feature ``name``.

    Args:
        name: Feature name (``agent``, ``map``, ``fusion``, ``global``, ...).
    """

    def __init__(self, name: str) -> None:
        super().__init__()
        self.name = name

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """Return ``x`` (``[M, D]``); ``mask`` (``[M]`` bool) marks rows that count."""
        return x

    def extra_repr(self) -> str:
        return repr(self.name)


@dataclass
class TapRecord:
    """A recorded feature ``[M, D]`` and the ``[M]`` bool mask of rows that count (or None)."""

    value: Tensor
    mask: Tensor | None = None

    def masked(self) -> Tensor:
        """The rows that count, ``[M', D]``."""
        return self.value if self.mask is None else self.value[self.mask]


def find_taps(model: nn.Module) -> dict[str, Tap]:
    """All taps of ``model`` by name; two taps of one name are an error."""
    taps: dict[str, Tap] = {}
    for module in model.modules():
        if isinstance(module, Tap):
            if module.name in taps:
                raise ValueError(f"{type(model).__name__} has two taps named {module.name!r}")
            taps[module.name] = module
    return taps


class TapRecorder:
    """Context manager collecting the features of every tap of ``model``.

    Example::

        with TapRecorder(model) as taps:
            out = model(batch)
        taps["agent"].value  # [N, D]

    Args:
        model: Any module containing :class:`Tap` s.
        names: Record only these taps (all when None); an unknown name is an error.
        detach: Store detached tensors (for a teacher or for logging).
    """

    def __init__(
        self, model: nn.Module, names: list[str] | None = None, detach: bool = False
    ) -> None:
        available = find_taps(model)
        if names is not None:
            unknown = sorted(set(names) - set(available))
            if unknown:
                raise KeyError(
                    f"{type(model).__name__} has no tap(s) {unknown}; it has {sorted(available)}"
                )
            available = {n: available[n] for n in names}
        self.taps = available
        self.detach = detach
        self.records: dict[str, TapRecord] = {}
        self._handles: list[RemovableHandle] = []

    def _hook(self, module: nn.Module, args: tuple[Any, ...], kwargs: dict[str, Any], out: Tensor):
        name: str = module.name  # type: ignore[assignment]
        if name in self.records:
            raise RuntimeError(f"tap {name!r} fired twice in one recording")
        mask = kwargs.get("mask", args[1] if len(args) > 1 else None)
        value = out.detach() if self.detach else out
        self.records[name] = TapRecord(value, mask)

    def __enter__(self) -> dict[str, TapRecord]:
        self.records = {}
        for tap in self.taps.values():
            self._handles.append(tap.register_forward_hook(self._hook, with_kwargs=True))
        return self.records

    def __exit__(self, *exc: object) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles.clear()
