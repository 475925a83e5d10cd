"""The training loop: single process, or DistributedDataParallel under ``torchrun``.

``train(config)`` trains an objective (a backbone alone, or a
:class:`~fokd_pyg.distill.Distiller`) and writes into ``config.out``:

* ``last.pt`` after every epoch (atomic, weights-only): model, objective, optimiser,
  scheduler, RNG states, epoch and the log, so that ``resume=True`` continues exactly
  like an uninterrupted run (the shuffling order depends only on the seed and the epoch);
* ``best.pt`` with ``val_data``: the network of the epoch with the lowest validation
  minFDE_6 so far (model, config, epoch, record), written before ``last.pt``;
* ``log.jsonl`` / ``log.csv``: one record per epoch (losses, learning rate, validation
  metrics, seconds), rewritten from the checkpoint after it (:mod:`~fokd_pyg.training.run_log`).

Before it opens any data, the loop checks the config
(:func:`~fokd_pyg.training.config.check_config`) and the run folder under its lock
(:mod:`~fokd_pyg.training.run_folder`: an occupied folder, a second process, a resumed
run that is another run are refused). A NaN or infinite loss stops the run with a
:class:`~fokd_pyg.training.errors.NonFiniteLoss` naming the epoch, the step and the
scenes of the batch; ``last.pt`` keeps the last finished epoch.

Under ``torchrun --nproc_per_node N`` (``WORLD_SIZE > 1``) every process trains on its
shard of each epoch (``DistributedSampler``; gloo on the CPU, nccl on CUDA), gradients are
averaged, validation metrics are reduced over all processes, and rank 0 checks and writes
the files.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import DistributedSampler
from torch_geometric.loader import DataLoader
from tqdm.auto import tqdm

from fokd_pyg.evaluate import evaluate
from fokd_pyg.training import run_folder
from fokd_pyg.training.checkpoint import (
    load_checkpoint,
    load_trained,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from fokd_pyg.training.config import TrainConfig, check_config
from fokd_pyg.training.distributed import Ranks, ShardedEval, mean_logs
from fokd_pyg.training.errors import NonFiniteLoss
from fokd_pyg.training.objective import PredictionObjective, predictor_of
from fokd_pyg.training.optim import apply_warmup, build_optimizer, retarget_schedule
from fokd_pyg.training.run_log import write_logs
from fokd_pyg.training.setup import (
    build_model,
    load_dataset,
    scenes_for,
    seed_everything,
    with_data_timing,
)
from fokd_pyg.training.tensorboard_log import EpochBoard
from fokd_pyg.training.warm_start import warm_start

__all__ = ["BEST_METRIC", "train"]

#: The validation metric ``best.pt`` minimises.
BEST_METRIC = "val/minFDE_6"


def train(
    config: TrainConfig,
    objective_factory: Callable[[TrainConfig, Any], nn.Module] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    wait: bool = False,
    reads: dict[str, str | None] | None = None,
) -> dict[str, Any]:
    """Train, checkpoint and log; returns the last epoch's log record.

    Args:
        config: The run's configuration.
        objective_factory: ``(config, train_dataset) -> objective`` (default: the
            backbone's own loss via :class:`PredictionObjective`). An objective with a
            ``prepare_dataset(dataset, progress) -> dataset`` method may wrap the
            training set (the teacher cache does).
        resume: Continue from ``config.out/last.pt`` (the same run; ``epochs`` may grow).
        overwrite: Start afresh in a folder that holds a run, deleting its files first.
        wait: Wait for another process training into ``config.out`` instead of failing.
        reads: Checkpoints the run reads besides ``init_from`` (option -> path), which
            may not lie in ``config.out``.
    """
    check_config(config)
    if config.threads:
        torch.set_num_threads(config.threads)
    config = with_data_timing(config)  # the model's steps are the data's (saved with it)
    ranks = Ranks(config.device)
    reads = {"init_from": config.init_from, **(reads or {})}
    try:
        lock = run_folder.claim(Path(config.out), wait) if ranks.main else nullcontext()
        with lock:
            if ranks.main:
                ckpt = run_folder.prepare(config, resume, overwrite, reads)
            else:
                ckpt = load_checkpoint(Path(config.out) / "last.pt") if resume else None
            return _train(config, objective_factory, ckpt, ranks)
    finally:
        ranks.close()


def _check_finite(
    loss: Tensor, batch: Any, epoch: int, step: int, ranks: Ranks, out: Path, done: int
) -> None:
    """Raise :class:`NonFiniteLoss` on every rank when any rank's loss is not finite."""
    bad = (~torch.isfinite(loss.detach())).float().reshape(1)
    if ranks.world > 1:
        dist.all_reduce(bad, op=dist.ReduceOp.MAX)
    if not bad.item():
        return
    ids = list(getattr(batch, "scene_id", None) or [])
    shown = ", ".join(map(str, ids[:20])) + (f" and {len(ids) - 20} more" if len(ids) > 20 else "")
    here = f"loss {float(loss.detach())} on scenes {shown}"
    if torch.isfinite(loss.detach()):
        here = "a non-finite loss on another process's batch"
    kept = f"{out / 'last.pt'} keeps epoch {done}" if done else "no checkpoint was written"
    raise NonFiniteLoss(
        f"epoch {epoch + 1}, step {step + 1}: {here}; training stopped, {kept} "
        "(a lower --lr, or a look at those scenes, may help)"
    )


def _is_better(record: dict[str, Any], best: dict[str, Any] | None) -> bool:
    value = record.get(BEST_METRIC)
    if not isinstance(value, float) or not math.isfinite(value):
        return False
    return best is None or value < best["value"]


def _train(
    config: TrainConfig,
    objective_factory: Callable[[TrainConfig, Any], nn.Module] | None,
    ckpt: dict[str, Any] | None,
    ranks: Ranks,
) -> dict[str, Any]:
    out = Path(config.out)
    progress = config.progress and ranks.main
    # before any data: a missing tensorboard package fails at once
    board = EpochBoard(out / "tensorboard") if config.tensorboard and ranks.main else None
    # read before any data: a bad checkpoint fails at once (a resumed run loads its own)
    init = None
    if objective_factory is None and config.init_from and ckpt is None:
        init = load_trained(config.init_from)[0]
    # both sources are opened (and an empty one refused) before any graph is built
    train_source = scenes_for(config, config.data, "data")
    val_source = scenes_for(config, config.val_data, "val_data") if config.val_data else None
    seed_everything(config.seed)
    train_set = load_dataset(train_source, config, config.limit, progress)
    val_set = None
    if val_source is not None:
        val_set = load_dataset(val_source, config, config.val_limit, progress)
    if objective_factory is None:
        model = build_model(config)
        if init is not None:
            done = warm_start(model, init)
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
    start_epoch, record, log, best = 0, {}, [], None
    if ckpt is not None:
        objective.load_state_dict(ckpt["objective"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        if ckpt["config"]["epochs"] != config.epochs:
            retarget_schedule(scheduler, config.epochs)
        set_rng_state(ckpt["rng"][ranks.rank] if ranks.world > 1 else ckpt["rng"][0])
        start_epoch, record = ckpt["epoch"] + 1, ckpt.get("record", {})
        log, best = list(ckpt.get("log", [])), ckpt.get("best")
        if ranks.main:
            write_logs(out, log)
    trained: nn.Module = objective
    if ranks.world > 1:
        trained = nn.parallel.DistributedDataParallel(objective, find_unused_parameters=True)
    sampler: DistributedSampler[Any] = DistributedSampler(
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
    warmup_steps = round(config.warmup_epochs * len(loader))
    for epoch in range(start_epoch, config.epochs):
        sampler.set_epoch(epoch)
        trained.train()
        start = time.perf_counter()
        sums: dict[str, float] = {}
        count = 0
        bar = tqdm(
            loader, desc=f"epoch {epoch + 1}/{config.epochs}", disable=not progress, leave=False
        )
        scheduled = [group["lr"] for group in optimizer.param_groups]
        warming = epoch * len(loader) < warmup_steps
        for step, batch in enumerate(bar):
            if warming:
                apply_warmup(optimizer, scheduled, epoch * len(loader) + step, warmup_steps)
            batch = batch.to(ranks.device)
            losses = trained(batch, epoch)
            _check_finite(losses["loss"], batch, epoch, step, ranks, out, epoch)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            optimizer.step()
            count += 1
            for key, value in losses.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach())
            bar.set_postfix(loss=f"{sums['loss'] / count:.3f}")
        for group, lr in zip(optimizer.param_groups, scheduled, strict=True):
            group["lr"] = lr
        lr = scheduled[0]
        scheduler.step()
        record = {"epoch": epoch, "lr": lr, **mean_logs(sums, max(count, 1), ranks)}
        if val_loader is not None:
            metrics = evaluate(predictor_of(trained), val_loader, device=ranks.device)
            record.update({f"val/{k}": v for k, v in metrics.items()})
        record["seconds"] = time.perf_counter() - start
        log.append(record)
        states: list[Any] = [rng_state()]
        if ranks.world > 1:
            states = [None] * ranks.world
            dist.all_gather_object(states, rng_state())
        improved = _is_better(record, best)
        if improved:
            best = {"epoch": epoch, "value": record[BEST_METRIC]}
        if ranks.main:
            state = {"objective": objective, "optimizer": optimizer, "scheduler": scheduler}
            _save(out, config, record, log, best, improved, state, states)
            if board is not None:
                board.add(record)
            if progress:
                shown = {k: round(v, 4) for k, v in record.items() if isinstance(v, float)}
                tqdm.write(f"epoch {epoch + 1}: {shown}")
    if board is not None:
        board.close()
    return record


def _save(
    out: Path,
    config: TrainConfig,
    record: dict[str, Any],
    log: list[dict[str, Any]],
    best: dict[str, Any] | None,
    improved: bool,
    state: dict[str, Any],
    states: list[Any],
) -> None:
    """``best.pt`` (when ``improved``), then ``last.pt``, then the logs: a run killed in
    between resumes into the same files."""
    objective = state["objective"]
    model = predictor_of(objective).state_dict()
    saved = asdict(config)
    epoch = record["epoch"]
    if improved:
        save_checkpoint(
            out / "best.pt", {"config": saved, "epoch": epoch, "record": record, "model": model}
        )
    save_checkpoint(
        out / "last.pt",
        {
            "config": saved,
            "epoch": epoch,
            "record": record,
            "log": log,
            "best": best,
            "model": model,
            "objective": objective.state_dict(),
            "optimizer": state["optimizer"].state_dict(),
            "scheduler": state["scheduler"].state_dict(),
            "rng": states,
        },
    )
    write_logs(out, log)
