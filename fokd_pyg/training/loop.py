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
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DistributedSampler
from torch_geometric.loader import DataLoader
from tqdm.auto import tqdm

from fokd_pyg.evaluate import evaluate
from fokd_pyg.files import exclusive_lock
from fokd_pyg.training.checkpoint import (
    load_checkpoint,
    load_trained,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from fokd_pyg.training.config import TrainConfig
from fokd_pyg.training.distributed import Ranks, ShardedEval, mean_logs
from fokd_pyg.training.objective import PredictionObjective, predictor_of
from fokd_pyg.training.optim import build_optimizer
from fokd_pyg.training.setup import build_model, load_dataset, seed_everything
from fokd_pyg.training.warm_start import warm_start

__all__ = ["train"]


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
    ranks = Ranks(config.device)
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
    ranks: Ranks,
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
        val_sampler = ShardedEval(len(val_set), ranks.rank, ranks.world)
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
        record = {"epoch": epoch, "lr": lr, **mean_logs(sums, max(count, 1), ranks)}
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
