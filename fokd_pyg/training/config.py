"""The run configuration: everything a training or distillation run depends on."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["RUN_DEFINING_FIELDS", "TrainConfig"]


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in every checkpoint).

    ``init_from``: a checkpoint whose network starts this (plain, not distilled) run
    wherever ``state_dict`` key and shape agree (:func:`fokd_pyg.training.warm_start.warm_start`);
    None: fresh initialisation.
    """

    backbone: str = "hivt-64"
    input: str = "map"
    data: str = "synthetic"
    val_data: str | None = None
    out: str = "runs/train"
    epochs: int = 64
    batch_size: int = 32
    lr: float = 5e-4
    weight_decay: float = 1e-4
    num_modes: int = 6
    seed: int = 0
    device: str = "cpu"
    limit: int | None = None
    val_limit: int | None = None
    cache_dir: str = ".cache/fokd"
    preprocess_workers: int = 0
    radius: float = 50.0
    proxy_stride: int = 1
    threads: int | None = None
    progress: bool = True
    shuffle: bool = True
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    distill: dict[str, Any] | None = None
    init_from: str | None = None


#: Config fields that change what a run trains (others: paths, threads, logging).
RUN_DEFINING_FIELDS = (
    "backbone", "input", "data", "epochs", "batch_size", "lr", "weight_decay", "num_modes",
    "seed", "limit", "radius", "proxy_stride", "shuffle", "model_kwargs", "distill",
    "init_from",
)  # fmt: skip
