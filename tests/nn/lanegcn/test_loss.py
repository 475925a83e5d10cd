"""fokd_pyg/nn/lanegcn/loss.py: LaneGCN's smooth-L1 + max-margin loss on hand cases."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.nn.lanegcn import LaneGCNLoss, lanegcn_loss
from fokd_pyg.nn.lanegcn.loss import last_step_mode


def _case(pi: list[float]) -> tuple[torch.Tensor, ...]:
    """One agent, three modes, two steps: mode 0 exact, mode 1 1 m off at the end, mode 2
    0.1 m off (closer to the best than ``cls_ignore``)."""
    y = torch.tensor([[[0.0, 0.0], [2.0, 0.0]]])
    loc = y.unsqueeze(1).repeat(1, 3, 1, 1)
    loc[0, 1, 1, 1] += 1.0
    loc[0, 2, 1, 1] += 0.1
    return loc, torch.tensor([pi]), y, torch.ones(1, 2, dtype=torch.bool)


def test_margin_counts_only_far_modes_below_the_margin() -> None:
    out = lanegcn_loss(*_case([0.0, 0.1, 5.0]))
    # best 0; mode 1 is pushed: margin 0.2 - (0.0 - 0.1); mode 2 is too close to count
    assert int(out["num_cls"]) == 1 and out["cls"].item() == pytest.approx(0.3)
    assert out["reg"].item() == 0.0 and out["loss"].item() == pytest.approx(0.3)
    out = lanegcn_loss(*_case([1.0, 0.1, 5.0]))  # margin 0.9 already >= 0.2
    assert int(out["num_cls"]) == 0 and out["cls"].item() == 0.0


def test_no_score_training_when_the_best_mode_is_far() -> None:
    loc, pi, y, valid = _case([0.0, 0.1, 5.0])
    loc = loc + torch.tensor([0.0, -3.0])  # final errors 3, 2, 2.9 m: the best is 2 m off
    assert int(lanegcn_loss(loc, pi, y, valid)["num_cls"]) == 0
    out = lanegcn_loss(loc, pi, y, valid, cls_th=10.0)  # modes 0 and 2 pushed below mode 1
    assert int(out["num_cls"]) == 2
    assert out["cls"].item() == pytest.approx(((0.2 - 0.1) + (0.2 + 4.9)) / 2)


def test_best_mode_at_the_last_valid_step_and_smooth_l1() -> None:
    y = torch.zeros(1, 3, 2)
    loc = torch.zeros(1, 2, 3, 2)
    loc[0, 0, 1, 0] = 0.5  # mode 0: 0.5 m off at step 1, exact at step 2
    loc[0, 1, 2, 0] = 9.0  # mode 1: exact at step 1, 9 m off at step 2
    valid = torch.tensor([[True, True, False]])
    has, best, dist = last_step_mode(loc, y, valid)
    assert has.tolist() == [True] and best.tolist() == [1] and dist.tolist() == [[0.5, 0.0]]
    out = lanegcn_loss(loc, torch.zeros(1, 2), y, valid)
    assert out["reg"].item() == 0.0 and int(out["num_reg"]) == 2
    valid[0, 2] = True  # now mode 0 is best; its step-1 error 0.5 -> 0.5 * 0.5^2
    out = lanegcn_loss(loc, torch.zeros(1, 2), y, valid)
    assert out["reg"].item() == pytest.approx(0.125 / 3)
    loc[0, 0, 1, 0] = 2.0  # beyond beta = 1: |e| - 0.5
    assert lanegcn_loss(loc, torch.zeros(1, 2), y, valid)["reg"].item() == pytest.approx(1.5 / 3)


def test_no_valid_step_gives_a_connected_zero() -> None:
    loc = torch.randn(2, 3, 4, 2, requires_grad=True)
    pi = torch.randn(2, 3, requires_grad=True)
    out = LaneGCNLoss()({"loc": loc, "pi": pi}, torch.zeros(2, 4, 2), torch.zeros(2, 4).bool())
    assert out["loss"].item() == 0.0
    out["loss"].backward()
    assert loc.grad is not None and pi.grad is not None


def test_an_agent_seen_only_at_the_first_future_step_is_left_out() -> None:
    loc, pi, y, valid = _case([0.0, 0.1, 5.0])
    loc, pi = loc.repeat(2, 1, 1, 1), pi.repeat(2, 1)
    y, valid = y.repeat(2, 1, 1), valid.repeat(2, 1)
    loc[1] += 3.0  # agent 1 is far off everywhere ...
    valid[1, 1] = False  # ... but seen only at step 0, as LaneGCN drops it
    ref = lanegcn_loss(*_case([0.0, 0.1, 5.0]))
    out = lanegcn_loss(loc, pi, y, valid)
    assert int(out["num_reg"]) == int(ref["num_reg"]) == 2
    assert int(out["num_cls"]) == 1 and out["loss"].item() == pytest.approx(ref["loss"].item())
