"""What a run is built from: seeded generators, its backbone and its cached datasets."""

from __future__ import annotations

import random
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from torch import nn

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.source import FirstScenes, SceneSource
from fokd_pyg.nn.registry import build_backbone, graph_options, reads_lane_edges
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.errors import UserError

__all__ = [
    "TIMING_KWARGS",
    "build_model",
    "check_timing",
    "data_timing",
    "load_dataset",
    "open_scenes",
    "scenes_for",
    "seed_everything",
    "with_data_timing",
]

#: The backbone arguments that set its timing (observed and predicted steps).
TIMING_KWARGS = ("historical_steps", "future_steps")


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


def open_scenes(spec: str, label: str = "data", lane_edges: bool = True) -> SceneSource:
    """The scene source of ``spec``, refused when it has no scenes; ``lane_edges`` as in
    :func:`~fokd_pyg.data.registry.open_source` (:func:`scenes_for` picks it for a run).

    Raises:
        UserError: naming ``label`` (the option that gave ``spec``) and the spec.
    """
    source = open_source(spec, lane_edges)
    if len(source) == 0:
        raise UserError(f"{label} {spec!r} has no scenes")
    return source


def scenes_for(config: TrainConfig, spec: str, label: str = "data") -> SceneSource:
    """:func:`open_scenes` for a run of ``config``: with the lane -> lane relations only
    when its backbone reads them (:func:`~fokd_pyg.nn.registry.reads_lane_edges`)."""
    return open_scenes(spec, label, lane_edges=reads_lane_edges(config.backbone))


def load_dataset(
    spec: str | SceneSource,
    config: TrainConfig,
    limit: int | None = None,
    progress: bool = True,
    label: str = "data",
) -> Any:
    """The cached graph dataset of source ``spec`` (a spec, opened by :func:`open_scenes`,
    or a source); with ``limit``, of its first ``limit`` scenes only (only they are read,
    built and cached, :class:`~fokd_pyg.data.source.FirstScenes`)."""
    source = scenes_for(config, spec, label) if isinstance(spec, str) else spec
    if limit is not None:
        source = FirstScenes(source, limit)
    graph_kwargs = {
        "radius": config.radius,
        "proxy_stride": config.proxy_stride,
        **graph_options(config.backbone, config.model_kwargs),
    }
    dataset: Any = SceneGraphDataset(
        source,
        config.cache_dir,
        graph_kwargs,
        workers=config.preprocess_workers,
        progress=progress,
        mmap={"auto": None, "on": True, "off": False}[config.cache_mmap],
    )
    return dataset


def data_timing(source: SceneSource) -> tuple[int, int]:
    """Observed and future steps ``(T_obs, T_fut)`` of a source's scenes (its first one)."""
    scene = source[0]
    return int(scene.historical_steps), int(scene.future_steps)


def with_data_timing(config: TrainConfig, source: SceneSource | None = None) -> TrainConfig:
    """``config`` with the backbone's timing (``historical_steps``, ``future_steps`` in
    ``model_kwargs``) taken from its training data, so that a model is built for the data
    it trains on and its checkpoint records the timing.

    Raises:
        UserError: when ``model_kwargs`` already gives a timing the data does not have,
            naming both.
    """
    source = source if source is not None else open_scenes(config.data, "data", lane_edges=False)
    timing = dict(zip(TIMING_KWARGS, data_timing(source), strict=True))
    kwargs = dict(config.model_kwargs)
    for key, value in timing.items():
        given = kwargs.get(key)
        if given is not None and given != value:
            raise UserError(
                f"the model is set for {key}={given} but data {config.data!r} has "
                f"{value} ({timing['historical_steps']} observed + {timing['future_steps']} "
                "future steps)"
            )
        kwargs[key] = value
    return replace(config, model_kwargs=kwargs)


def check_timing(model: nn.Module, source: SceneSource, checkpoint: str, spec: str) -> None:
    """Refuse to evaluate ``model`` (from ``checkpoint``) on data of another timing.

    Raises:
        UserError: naming the checkpoint's and the data's observed + future steps.
    """
    obs, fut = data_timing(source)
    mine = (getattr(model, "historical_steps", obs), getattr(model, "future_steps", fut))
    if mine != (obs, fut):
        raise UserError(
            f"checkpoint {checkpoint} predicts {mine[1]} future steps from {mine[0]} observed "
            f"ones; data {spec!r} has {obs} observed + {fut} future steps"
        )
