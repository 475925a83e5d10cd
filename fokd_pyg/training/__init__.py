"""The training stack: configuration, loop, optimiser, checkpoints, objectives.

* :mod:`~fokd_pyg.training.config`: :class:`TrainConfig`, what a run depends on;
* :mod:`~fokd_pyg.training.options`: declared fields: help, checks and flags in one place;
* :mod:`~fokd_pyg.training.recipes`: a backbone's recipe filled into a config;
* :mod:`~fokd_pyg.training.setup`: the run's backbone and cached datasets;
* :mod:`~fokd_pyg.training.loop`: :func:`train` (one process, or DDP under ``torchrun``);
* :mod:`~fokd_pyg.training.run_folder`: one run per folder: lock, overwrite, resume check;
* :mod:`~fokd_pyg.training.run_log`: ``log.jsonl`` and ``log.csv``;
* :mod:`~fokd_pyg.training.distributed`: the process group;
* :mod:`~fokd_pyg.training.optim`: AdamW and the cosine schedule;
* :mod:`~fokd_pyg.training.checkpoint`: weights-only checkpoints and :func:`load_trained`;
* :mod:`~fokd_pyg.training.export`: a trained network as one ``.safetensors`` file;
* :mod:`~fokd_pyg.training.errors`: the errors a person fixes;
* :mod:`~fokd_pyg.training.objective`: what the loop minimises;
* :mod:`~fokd_pyg.training.warm_start`: a network started from another's weights;
* :mod:`~fokd_pyg.training.experiment`: teacher / mapless / FOKD under one budget.
"""

from __future__ import annotations

from fokd_pyg.training.checkpoint import load_trained, trained_config
from fokd_pyg.training.config import TrainConfig, check_config
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.loop import train
from fokd_pyg.training.setup import build_model, load_dataset

__all__ = [
    "TrainConfig",
    "UserError",
    "build_model",
    "check_config",
    "load_dataset",
    "load_trained",
    "train",
    "trained_config",
]
