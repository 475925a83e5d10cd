"""A run's epoch scalars as TensorBoard events (``fokd train --tensorboard``).

:class:`EpochBoard` writes every number of an epoch's log record (``train/loss``,
``lr``, ``val/minFDE_6``, ``seconds``, ...) as a scalar at step ``epoch`` into
``OUT/tensorboard``, beside ``log.jsonl`` and ``log.csv``, which stay the record of the
run: the events are a view for ``tensorboard --logdir OUT``. A resumed run appends a
new event file from the resumed epoch on. Writing needs the optional ``tensorboard``
package (``pip install 'fokd_pyg[tensorboard]'``); without it the run is refused
before any data is read.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from fokd_pyg.training.errors import UserError

__all__ = ["EpochBoard"]


class EpochBoard:
    """TensorBoard scalars of a run's epochs in ``folder``.

    Raises:
        UserError: when the ``tensorboard`` package is not installed.
    """

    def __init__(self, folder: str | Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:  # torch's writer needs the tensorboard package
            raise UserError(
                "--tensorboard needs the tensorboard package: pip install "
                f"'fokd_pyg[tensorboard]' ({exc})"
            ) from exc
        self.folder = Path(folder)
        self._writer_class = SummaryWriter
        self._writer: Any = None  # made at the first epoch: a refused run leaves no folder

    def add(self, record: dict[str, Any]) -> None:
        """Write the finite numbers of one epoch's log ``record`` at step ``record["epoch"]``."""
        if self._writer is None:
            self._writer = self._writer_class(log_dir=str(self.folder))
        step = int(record["epoch"])
        for name, value in record.items():
            is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if name != "epoch" and is_number and math.isfinite(value):
                self._writer.add_scalar(name, value, step)
        self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
