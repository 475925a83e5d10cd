"""HiVT's optimiser: AdamW with weight decay on weights of Linear / Conv / attention /
recurrent layers only, and cosine annealing stepped per epoch; optionally a linear
warm-up per optimiser step (:func:`apply_warmup`) on top of the cosine value.

A run resumed with another number of epochs keeps its cosine schedule exact:
:func:`retarget_schedule` re-anchors it at the resumed epoch, so that every later epoch
gets the learning rate a run started with the new number of epochs has at that epoch.
"""

from __future__ import annotations

import math

from torch import nn, optim

__all__ = ["apply_warmup", "build_optimizer", "decay_groups", "retarget_schedule"]

_DECAY_MODULES = (
    nn.Linear,
    nn.Conv1d,
    nn.Conv2d,
    nn.Conv3d,
    nn.MultiheadAttention,
    nn.LSTM,
    nn.LSTMCell,
    nn.GRU,
    nn.GRUCell,
)


def decay_groups(model: nn.Module) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
    """Split the trainable parameters into (with weight decay, without).

    Decayed: parameters whose name contains ``weight`` in a Linear / Conv /
    MultiheadAttention / LSTM / GRU module. Not decayed: biases, norms, embeddings,
    learned tokens and everything else. Every trainable parameter lands in exactly one
    group.
    """
    decay: dict[int, nn.Parameter] = {}
    for module in model.modules():
        if isinstance(module, _DECAY_MODULES):
            for name, p in module.named_parameters(recurse=False):
                if "weight" in name and p.requires_grad:
                    decay[id(p)] = p
    no_decay = [p for p in model.parameters() if p.requires_grad and id(p) not in decay]
    return list(decay.values()), no_decay


def build_optimizer(
    model: nn.Module, lr: float = 5e-4, weight_decay: float = 1e-4, epochs: int = 64
) -> tuple[optim.AdamW, optim.lr_scheduler.CosineAnnealingLR]:
    """AdamW over :func:`decay_groups` and a per-epoch cosine schedule over ``epochs``."""
    decay, no_decay = decay_groups(model)
    optimizer = optim.AdamW(
        [
            {"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ],
        lr=lr,
    )
    scheduler = optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(epochs, 1))
    return optimizer, scheduler


def retarget_schedule(scheduler: optim.lr_scheduler.CosineAnnealingLR, epochs: int) -> None:
    """Make ``scheduler`` anneal over ``epochs`` from its current epoch on: each param
    group's learning rate is set to the closed-form cosine value at the current epoch
    for ``T_max = epochs`` (later steps follow that cosine)."""
    scheduler.T_max = max(epochs, 1)
    epoch = min(scheduler.last_epoch, scheduler.T_max)
    weight = (1 + math.cos(math.pi * epoch / scheduler.T_max)) / 2
    groups = scheduler.optimizer.param_groups
    for group, base in zip(groups, scheduler.base_lrs):
        group["lr"] = scheduler.eta_min + (base - scheduler.eta_min) * weight
    scheduler._last_lr = [group["lr"] for group in groups]


def apply_warmup(
    optimizer: optim.Optimizer, scheduled: list[float], step: int, warmup_steps: int
) -> None:
    """Set each param group's learning rate for optimiser step ``step`` (0-based, counted
    over the whole run) of a linear warm-up: ``scheduled * min(1, (step + 1) / warmup_steps)``.

    ``scheduled`` holds the groups' learning rates of the epoch's cosine schedule; the
    caller puts them back before ``scheduler.step()``, so the cosine schedule (which
    updates from the current value) is the same with or without warm-up.
    """
    factor = 1.0 if warmup_steps <= 0 else min(1.0, (step + 1) / warmup_steps)
    for group, lr in zip(optimizer.param_groups, scheduled, strict=True):
        group["lr"] = lr * factor
