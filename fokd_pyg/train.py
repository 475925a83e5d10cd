"""The training loop: single process, or DistributedDataParallel under ``torchrun``.

``train(config)`` trains an objective (a backbone alone, or a
:class:`~fokd_pyg.distill.Distiller`) and writes into ``config.out``:

* ``last.pt`` after every epoch (atomic): model, objective, optimiser, scheduler, RNG
  states and epoch, so that ``resume=True`` continues exactly like an uninterrupted run
  (the shuffling order depends only on the seed and the epoch);
* ``log.jsonl``: one JSON object per epoch (losses, learning rate, validation metrics,
  seconds).

Under ``torchrun --nproc_per_node N`` (``WORLD_SIZE > 1``) every process trains on its
shard of each epoch (``DistributedSampler``; gloo on the CPU, nccl on CUDA), gradients are
averaged, validation metrics are reduced over all processes, and rank 0 writes the files.
"""

from __future__ import annotations

import json
import os
import random
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DistributedSampler, Subset
from torch_geometric.loader import DataLoader
from tqdm.auto import tqdm

from fokd_pyg.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.evaluate import evaluate
from fokd_pyg.locks import exclusive_lock
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.objective import PredictionObjective, predictor_of
from fokd_pyg.optim import build_optimizer
from fokd_pyg.warm_start import warm_start

__all__ = [
    "TrainConfig",
    "build_model",
    "load_dataset",
    "load_trained",
    "train",
    "trained_config",
]


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in every checkpoint).

    ``init_from``: a checkpoint whose network starts this (plain, not distilled) run
    wherever ``state_dict`` key and shape agree (:func:`fokd_pyg.warm_start.warm_start`);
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


def seed_everything(seed: int) -> None:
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


def load_dataset(
    spec: str, config: TrainConfig, limit: int | None = None, progress: bool = True
) -> Any:
    """The cached graph dataset of source ``spec`` (first ``limit`` scenes when given)."""
    source = open_source(spec)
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


class _Ranks:
    """The process group of this run (a single process when not under torchrun)."""

    def __init__(self, device: str) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = torch.device(device)
        if self.device.type == "cuda":
            if not torch.cuda.is_available():
                raise RuntimeError("--device cuda given but CUDA is not available")
            self.device = torch.device("cuda", self.local_rank)
            torch.cuda.set_device(self.device)
        self.owns_group = self.world > 1 and not dist.is_initialized()
        if self.owns_group:
            dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def close(self) -> None:
        if self.owns_group:
            dist.destroy_process_group()


class _ShardedEval(torch.utils.data.Sampler):
    """Indices ``rank, rank + world, ...`` without padding (exact reduced metrics)."""

    def __init__(self, size: int, rank: int, world: int) -> None:
        self.indices = list(range(rank, size, world))

    def __iter__(self):  # type: ignore[override]
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def _mean_logs(sums: dict[str, float], count: int, ranks: _Ranks) -> dict[str, float]:
    keys = sorted(sums)
    values = torch.tensor([sums[k] for k in keys] + [float(count)], dtype=torch.float64)
    if ranks.world > 1:
        dist.all_reduce(values)
    return {f"train/{k}": float(v / values[-1]) for k, v in zip(keys, values[:-1])}


def train(
    config: TrainConfig,
    objective_factory: Callable[[TrainConfig, Any], nn.Module] | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """Train, checkpoint and log; returns the last epoch's log record.

    Args:
        config: The run's configuration.
        objective_factory: ``(config, train_dataset) -> objective`` (default: the
            backbone's own loss via :class:`PredictionObjective`). An objective with a
            ``prepare_dataset(dataset, progress) -> dataset`` method may wrap the
            training set (the teacher cache does).
        resume: Continue from ``config.out/last.pt``.
    """
    if config.threads:
        torch.set_num_threads(config.threads)
    ranks = _Ranks(config.device)
    try:
        # one process per run folder: a second one waits (a comparison's student job
        # may target a folder that a command-line run is still training)
        lock = (
            exclusive_lock(
                Path(config.out) / ".train.lock",
                f"{config.out} is being trained by another process; waiting for it",
            )
            if ranks.main
            else nullcontext()
        )
        with lock:
            return _train(config, objective_factory, resume, ranks)
    finally:
        ranks.close()


def _train(
    config: TrainConfig,
    objective_factory: Callable[[TrainConfig, Any], nn.Module] | None,
    resume: bool,
    ranks: _Ranks,
) -> dict[str, Any]:
    out = Path(config.out)
    seed_everything(config.seed)
    progress = config.progress and ranks.main
    train_set = load_dataset(config.data, config, config.limit, progress)
    val_set = (
        load_dataset(config.val_data, config, config.val_limit, progress)
        if config.val_data
        else None
    )
    if objective_factory is None:
        model = build_model(config)
        if config.init_from and not resume:  # a resumed run loads its own state
            done = warm_start(model, load_trained(config.init_from)[0])
            if progress:
                print(f"initialised from {config.init_from}: {done.summary()}")
        objective: nn.Module = PredictionObjective(model)
    else:
        objective = objective_factory(config, train_set)
    prepare = getattr(objective, "prepare_dataset", None)
    if prepare is not None:  # e.g. attach a teacher cache
        train_set = prepare(train_set, progress)
    objective.to(ranks.device)
    optimizer, scheduler = build_optimizer(objective, config.lr, config.weight_decay, config.epochs)
    start_epoch, record = 0, {}
    ckpt_path = out / "last.pt"
    if resume:
        ckpt = load_checkpoint(ckpt_path)
        objective.load_state_dict(ckpt["objective"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"][ranks.rank] if ranks.world > 1 else ckpt["rng"][0])
        start_epoch, record = ckpt["epoch"] + 1, ckpt.get("record", {})
    trained: nn.Module = objective
    if ranks.world > 1:
        trained = nn.parallel.DistributedDataParallel(objective, find_unused_parameters=True)
    sampler = DistributedSampler(
        train_set,
        num_replicas=ranks.world,
        rank=ranks.rank,
        shuffle=config.shuffle,
        seed=config.seed,
    )
    loader = DataLoader(train_set, batch_size=config.batch_size, sampler=sampler)
    val_loader = None
    if val_set is not None:
        val_sampler = _ShardedEval(len(val_set), ranks.rank, ranks.world)
        val_loader = DataLoader(val_set, batch_size=config.batch_size, sampler=val_sampler)
    if ranks.main:
        out.mkdir(parents=True, exist_ok=True)
    for epoch in range(start_epoch, config.epochs):
        sampler.set_epoch(epoch)
        trained.train()
        start = time.perf_counter()
        sums: dict[str, float] = {}
        count = 0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.epochs}", disable=not progress)
        for batch in bar:
            batch = batch.to(ranks.device)
            losses = trained(batch, epoch)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            optimizer.step()
            count += 1
            for key, value in losses.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach())
            bar.set_postfix(loss=f"{sums['loss'] / count:.3f}")
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        record = {"epoch": epoch, "lr": lr, **_mean_logs(sums, max(count, 1), ranks)}
        if val_loader is not None:
            metrics = evaluate(predictor_of(trained), val_loader, device=ranks.device)
            record.update({f"val/{k}": v for k, v in metrics.items()})
        record["seconds"] = time.perf_counter() - start
        states = [rng_state()]
        if ranks.world > 1:
            states = [None] * ranks.world
            dist.all_gather_object(states, rng_state())
        if ranks.main:
            save_checkpoint(
                ckpt_path,
                {
                    "config": asdict(config),
                    "epoch": epoch,
                    "record": record,
                    "model": predictor_of(objective).state_dict(),
                    "objective": objective.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "rng": states,
                },
            )
            with open(out / "log.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")
            if progress:
                shown = {k: round(v, 4) for k, v in record.items() if isinstance(v, float)}
                tqdm.write(f"epoch {epoch + 1}: {shown}")
    return record


def _config_of(ckpt: dict[str, Any]) -> TrainConfig:
    known = set(TrainConfig.__dataclass_fields__)
    return TrainConfig(**{k: v for k, v in ckpt["config"].items() if k in known})


def trained_config(path: str | os.PathLike[str]) -> TrainConfig:
    """The config a checkpoint was trained with."""
    return _config_of(load_checkpoint(path))


def load_trained(
    path: str | os.PathLike[str], device: str = "cpu"
) -> tuple[nn.Module, TrainConfig]:
    """The trained network of a checkpoint (for a distilled run: the student) and its config."""
    ckpt = load_checkpoint(path)
    config = _config_of(ckpt)
    model = build_model(config)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), config
