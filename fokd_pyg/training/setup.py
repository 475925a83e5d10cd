"""What a run is built from: seeded generators, its backbone and its cached datasets."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import Subset

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.source import SceneSource
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.errors import UserError

__all__ = ["build_model", "load_dataset", "open_scenes", "seed_everything"]


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build_model(config: TrainConfig, input: str | None = None) -> nn.Module:
    """The backbone of ``config`` (``input`` overrides ``config.input``)."""
    return build_backbone(
        config.backbone,
        input or config.input,
        num_modes=config.num_modes,
        **config.model_kwargs,
    )


def open_scenes(spec: str, label: str = "data") -> SceneSource:
    """The scene source of ``spec``, refused when it has no scenes.

    Raises:
        UserError: naming ``label`` (the option that gave ``spec``) and the spec.
    """
    source = open_source(spec)
    if len(source) == 0:
        raise UserError(f"{label} {spec!r} has no scenes")
    return source


def load_dataset(
    spec: str | SceneSource,
    config: TrainConfig,
    limit: int | None = None,
    progress: bool = True,
    label: str = "data",
) -> Any:
    """The cached graph dataset of source ``spec`` (a spec, opened by :func:`open_scenes`,
    or a source), the first ``limit`` scenes when given."""
    source = open_scenes(spec, label) if isinstance(spec, str) else spec
    graph_kwargs = {"radius": config.radius, "proxy_stride": config.proxy_stride}
    dataset = SceneGraphDataset(
        source,
        config.cache_dir,
        graph_kwargs,
        workers=config.preprocess_workers,
        progress=progress,
    )
    if limit is not None:
        dataset = Subset(dataset, range(min(limit, len(dataset))))
    return dataset
