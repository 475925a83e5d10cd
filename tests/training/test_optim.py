"""Tests for fokd_pyg/optim.py: HiVT's weight-decay split and the cosine schedule."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from fokd_pyg.training.optim import build_optimizer, decay_groups


class _Net(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(3, 4)
        self.norm = nn.LayerNorm(4)
        self.emb = nn.Embedding(5, 4)
        self.attn = nn.MultiheadAttention(4, 2)
        self.gru = nn.GRU(4, 4)
        self.token = nn.Parameter(torch.zeros(4))
        self.frozen = nn.Linear(2, 2)
        self.frozen.requires_grad_(False)


def test_decay_split_matches_hivt() -> None:
    net = _Net()
    decay, no_decay = decay_groups(net)
    names = {id(p): n for n, p in net.named_parameters()}
    assert sorted(names[id(p)] for p in decay) == sorted(
        [
            "lin.weight",
            "attn.in_proj_weight",
            "attn.out_proj.weight",
            "gru.weight_ih_l0",
            "gru.weight_hh_l0",
        ]
    )
    assert "token" in {names[id(p)] for p in no_decay}
    assert "emb.weight" in {names[id(p)] for p in no_decay}
    assert "norm.weight" in {names[id(p)] for p in no_decay}
    trainable = [p for p in net.parameters() if p.requires_grad]
    assert len(decay) + len(no_decay) == len(trainable)


def test_cosine_schedule_per_epoch() -> None:
    optimizer, scheduler = build_optimizer(_Net(), lr=1.0, weight_decay=0.1, epochs=4)
    assert [g["weight_decay"] for g in optimizer.param_groups] == [0.1, 0.0]
    lrs = []
    for _ in range(4):
        lrs.append(optimizer.param_groups[0]["lr"])
        scheduler.step()
    expected = [0.5 * (1 + math.cos(math.pi * e / 4)) for e in range(4)]
    assert all(math.isclose(a, b, rel_tol=1e-9) for a, b in zip(lrs, expected))


def test_retarget_schedule_follows_the_longer_cosine_from_the_current_epoch() -> None:
    from fokd_pyg.training.optim import retarget_schedule

    optimizer, scheduler = build_optimizer(_Net(), lr=1.0, epochs=2)
    optimizer.step()
    scheduler.step()  # one epoch of a 2-epoch run done
    retarget_schedule(scheduler, 5)
    lrs = []
    for _ in range(4):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    expected = [0.5 * (1 + math.cos(math.pi * e / 5)) for e in range(1, 5)]
    assert all(math.isclose(a, b, rel_tol=1e-9) for a, b in zip(lrs, expected))


def test_warmup_scales_the_scheduled_rate_linearly_then_leaves_it() -> None:
    from fokd_pyg.training.optim import apply_warmup

    optimizer, _ = build_optimizer(_Net(), lr=1e-2, epochs=4)
    scheduled = [g["lr"] for g in optimizer.param_groups]
    seen = []
    for step in range(6):
        apply_warmup(optimizer, scheduled, step, warmup_steps=4)
        seen.append(optimizer.param_groups[0]["lr"])
    assert seen == pytest.approx([2.5e-3, 5e-3, 7.5e-3, 1e-2, 1e-2, 1e-2])
    assert all(g["lr"] == pytest.approx(1e-2) for g in optimizer.param_groups)
    apply_warmup(optimizer, scheduled, 0, warmup_steps=0)  # no warm-up: the scheduled rate
    assert optimizer.param_groups[1]["lr"] == pytest.approx(1e-2)
