"""The training stack: configuration, loop, optimiser, checkpoints, objectives.

* :mod:`~fokd_pyg.training.config`: :class:`TrainConfig`, what a run depends on;
* :mod:`~fokd_pyg.training.setup`: the run's backbone and cached datasets;
* :mod:`~fokd_pyg.training.loop`: :func:`train` (one process, or DDP under ``torchrun``);
* :mod:`~fokd_pyg.training.distributed`: the process group;
* :mod:`~fokd_pyg.training.optim`: AdamW and the cosine schedule;
* :mod:`~fokd_pyg.training.checkpoint`: checkpoints and :func:`load_trained`;
* :mod:`~fokd_pyg.training.objective`: what the loop minimises;
* :mod:`~fokd_pyg.training.warm_start`: a network started from another's weights;
* :mod:`~fokd_pyg.training.experiment`: teacher / mapless / FOKD under one budget.
"""

from __future__ import annotations

from fokd_pyg.training.checkpoint import load_trained, trained_config
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.loop import train
from fokd_pyg.training.setup import build_model, load_dataset

__all__ = ["TrainConfig", "build_model", "load_dataset", "load_trained", "train", "trained_config"]
