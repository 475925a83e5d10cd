"""Tests for fokd_pyg/metrics.py: minADE/minFDE/MR/brier-minFDE and their accumulator."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fokd_pyg.metrics import (
    ForecastMetrics,
    brier_min_fde,
    final_errors,
    is_missed,
    min_ade,
    min_fde,
    min_fde_mode,
    top_k_modes,
)


def hand_case() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two agents, K = 2 modes, T = 2 steps.

    Agent 0, target (1, 0), (2, 0): mode 0 errs by (0, 3) -> ADE 1.5, FDE 3; mode 1 errs
    by (4, 1) -> ADE 2.5, FDE 1. The min-FDE mode is 1, so minADE is 2.5, not 1.5.
    Probabilities 3 : 1 -> p(mode 1) = 0.25, brier = 1 + 0.75^2 = 1.5625. Hit.
    Agent 1, target at the origin: mode 0 ends at (3, 4) (FDE 5), mode 1 at (0, 2.5)
    (FDE 2.5, ADE (0 + 2.5) / 2 = 1.25). Miss. p(mode 1) = 0.5 -> brier 2.75.
    """
    pred = torch.tensor(
        [
            [[[1.0, 0.0], [2.0, 3.0]], [[1.0, 4.0], [2.0, 1.0]]],
            [[[0.0, 0.0], [3.0, 4.0]], [[0.0, 0.0], [0.0, 2.5]]],
        ]
    )
    target = torch.tensor([[[1.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    prob = torch.tensor([[3.0, 1.0], [0.2, 0.2]])
    return pred, target, prob


def test_hand_computed_per_agent() -> None:
    pred, target, prob = hand_case()
    assert torch.allclose(final_errors(pred, target), torch.tensor([[3.0, 1.0], [5.0, 2.5]]))
    assert min_fde_mode(pred, target).tolist() == [1, 1]
    assert torch.allclose(min_fde(pred, target), torch.tensor([1.0, 2.5]))
    assert torch.allclose(min_ade(pred, target), torch.tensor([2.5, 1.25]))
    assert is_missed(pred, target).tolist() == [False, True]
    assert is_missed(pred, target, threshold=2.5).tolist() == [False, False]  # strict >
    assert torch.allclose(brier_min_fde(pred, target, prob), torch.tensor([1.5625, 2.75]))


def test_accumulator_hand_computed_and_reset() -> None:
    pred, target, prob = hand_case()
    metrics = ForecastMetrics(k=2)
    metrics.update(pred[:1], target[:1], prob[:1])
    metrics.update(pred[1:], target[1:], prob[1:])
    got = metrics.compute()
    assert list(got) == ["minADE_2", "minFDE_2", "MR_2", "brier-minFDE_2"]
    want = [(2.5 + 1.25) / 2, (1.0 + 2.5) / 2, 0.5, (1.5625 + 2.75) / 2]
    assert list(got.values()) == pytest.approx(want)
    assert metrics.count == 2
    metrics.reset()
    assert metrics.count == 0 and all(math.isnan(v) for v in metrics.compute().values())


def test_brier_is_nan_without_probabilities_and_valid_skips_agents() -> None:
    pred, target, _ = hand_case()
    metrics = ForecastMetrics(k=2)
    valid = torch.ones(2, 2, dtype=torch.bool)
    valid[1, 0] = False  # agent 1 has a gap in its future: skipped
    metrics.update(pred, target, valid=valid)
    got = metrics.compute()
    assert metrics.count == 1
    assert got["minADE_2"] == pytest.approx(2.5) and got["MR_2"] == 0.0
    assert math.isnan(got["brier-minFDE_2"])
    metrics.update(pred, target, valid=torch.tensor([False, False]))
    assert metrics.count == 1


def test_more_modes_than_k_keeps_the_most_probable() -> None:
    pred, target, prob = hand_case()
    # mode 1 has the best FDE but the lowest probability: with k = 1 mode 0 is scored
    chosen, chosen_prob = top_k_modes(pred, prob, 1)
    assert torch.equal(chosen[0, 0], pred[0, 0]) and chosen_prob[0].item() == 3.0
    metrics = ForecastMetrics(k=1)
    metrics.update(pred[:1], target[:1], prob[:1])
    got = metrics.compute()
    assert got["minFDE_1"] == pytest.approx(3.0) and got["minADE_1"] == pytest.approx(1.5)
    assert got["brier-minFDE_1"] == pytest.approx(3.0)  # renormalised over one mode: p = 1
    assert got["MR_1"] == 1.0


def test_input_errors() -> None:
    pred, target, prob = hand_case()
    with pytest.raises(ValueError, match="need at least 3 modes"):
        ForecastMetrics(k=3).update(pred, target, prob)
    with pytest.raises(ValueError, match="needs their probabilities"):
        ForecastMetrics(k=1).update(pred, target)
    with pytest.raises(ValueError, match=r"target must be \[2, 2, 2\]"):
        min_fde(pred, target[:, :1])
    with pytest.raises(ValueError, match="non-negative"):
        brier_min_fde(pred, target, -prob)
    with pytest.raises(ValueError, match="positive sum"):
        brier_min_fde(pred, target, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="valid must be"):
        ForecastMetrics(k=2).update(pred, target, valid=torch.ones(3, dtype=torch.bool))


def test_equals_av2_on_random_inputs() -> None:
    av2_metrics = pytest.importorskip(
        "av2.datasets.motion_forecasting.eval.metrics",
        reason="av2 is not installed (pip install av2); CI installs it",
    )
    rng = np.random.default_rng(0)
    for k, t in ((6, 30), (1, 60), (3, 7)):
        b = 40
        target = rng.normal(size=(b, t, 2)).cumsum(axis=1)
        pred = target[:, None] + rng.normal(scale=1.5, size=(b, k, t, 2))
        prob = rng.dirichlet(np.ones(k), size=b)
        want = {"ade": [], "fde": [], "miss": [], "brier": []}
        for i in range(b):
            fde = av2_metrics.compute_fde(pred[i], target[i])
            j = int(np.argmin(fde))
            want["ade"].append(av2_metrics.compute_ade(pred[i], target[i])[j])
            want["fde"].append(fde[j])
            want["miss"].append(av2_metrics.compute_is_missed_prediction(pred[i], target[i])[j])
            want["brier"].append(
                av2_metrics.compute_brier_fde(pred[i], target[i], prob[i], normalize=True)[j]
            )
        p, y, w = torch.from_numpy(pred), torch.from_numpy(target), torch.from_numpy(prob)
        np.testing.assert_allclose(min_ade(p, y).numpy(), want["ade"], rtol=1e-12)
        np.testing.assert_allclose(min_fde(p, y).numpy(), want["fde"], rtol=1e-12)
        np.testing.assert_array_equal(is_missed(p, y).numpy(), want["miss"])
        np.testing.assert_allclose(brier_min_fde(p, y, w).numpy(), want["brier"], rtol=1e-12)
        metrics = ForecastMetrics(k=k)
        metrics.update(p.float(), y.float(), w.float())
        got = list(metrics.compute().values())
        means = [float(np.mean(want[name])) for name in ("ade", "fde", "miss", "brier")]
        assert got == pytest.approx(means, rel=1e-5)


_RANK_SCRIPT = """
import json, sys
import torch, torch.distributed as dist
from fokd_pyg.metrics import ForecastMetrics

rank, folder = int(sys.argv[1]), sys.argv[2]
dist.init_process_group("gloo", init_method=f"file://{folder}/init", rank=rank, world_size=2)
pred, target, prob = torch.load(f"{folder}/rank{rank}.pt")
metrics = ForecastMetrics(k=2)
metrics.update(pred, target, prob)
result = {"global": metrics.compute(), "local": metrics.compute(sync=False)}
with open(f"{folder}/rank{rank}.json", "w") as f:
    json.dump(result, f)
dist.destroy_process_group()
"""


def test_reduces_across_two_gloo_processes(tmp_path: Path) -> None:
    pred, target, prob = hand_case()
    # rank 0 gets agent 0, rank 1 gets agent 1 twice: unequal counts per rank
    parts = [(pred[:1], target[:1], prob[:1]), (pred[[1, 1]], target[[1, 1]], prob[[1, 1]])]
    for rank, part in enumerate(parts):
        torch.save(part, tmp_path / f"rank{rank}.pt")
    procs = [
        subprocess.Popen([sys.executable, "-c", _RANK_SCRIPT, str(rank), str(tmp_path)])
        for rank in range(2)
    ]
    try:
        assert [p.wait(timeout=120) for p in procs] == [0, 0]
    finally:
        for p in procs:
            p.kill()
    whole = ForecastMetrics(k=2)
    for part in parts:
        whole.update(*part)
    want = whole.compute()
    for rank, part in enumerate(parts):
        result = json.loads((tmp_path / f"rank{rank}.json").read_text())
        assert result["global"] == pytest.approx(want)
        alone = ForecastMetrics(k=2)
        alone.update(*part)
        assert result["local"] == pytest.approx(alone.compute())
        assert result["local"] != pytest.approx(want)


def test_constant_velocity_on_argoverse1_mini_val_matches_anchor(shared_data: Path) -> None:
    """The reference figures: constant velocity from the last two observed steps on the focal agents
    of Argoverse 1 mini val gives minADE_1 4.00, minFDE_1 8.27, MR_1 0.821."""
    with np.load(shared_data / "argoverse1_mini" / "val.npz", allow_pickle=False) as z:
        focal = z["agent_xy"][z["agent_ptr"][:-1]]  # agent 0 of every scene: [S, 50, 2]
    velocity = focal[:, 19] - focal[:, 18]
    pred = focal[:, 19, None] + velocity[:, None] * np.arange(1, 31)[None, :, None]
    metrics = ForecastMetrics(k=1)
    metrics.update(torch.from_numpy(pred[:, None]), torch.from_numpy(focal[:, 20:]))
    got = metrics.compute()
    assert metrics.count == 616
    assert round(got["minADE_1"], 2) == 4.00 and round(got["minFDE_1"], 2) == 8.27
    assert round(got["MR_1"], 3) == 0.821
