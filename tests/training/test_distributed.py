"""Tests for fokd_pyg/training/distributed.py: the single-process group, the sharded
evaluation sampler and the mean of the per-epoch sums."""

from __future__ import annotations

import pytest
import torch

from fokd_pyg.training.distributed import Ranks, ShardedEval, mean_logs


@pytest.mark.parametrize(("size", "world"), [(10, 3), (7, 7), (2, 4), (0, 2), (5, 1)])
def test_sharded_eval_covers_every_index_once_without_padding(size: int, world: int) -> None:
    shards = [ShardedEval(size, rank, world) for rank in range(world)]
    assert sorted(i for shard in shards for i in shard) == list(range(size))
    assert sum(len(shard) for shard in shards) == size
    for rank, shard in enumerate(shards):
        assert list(shard) == list(range(rank, size, world)) and len(shard) == len(list(shard))


def test_a_process_outside_torchrun_is_rank_zero_of_one(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    ranks = Ranks("cpu")
    assert (ranks.world, ranks.rank, ranks.local_rank) == (1, 0, 0)
    assert ranks.main and not ranks.owns_group and ranks.device == torch.device("cpu")
    ranks.close()  # nothing to destroy
    monkeypatch.setenv("RANK", "2")
    assert not Ranks("cpu").main


@pytest.mark.skipif(torch.cuda.is_available(), reason="the error is for machines without CUDA")
def test_cuda_without_cuda_is_refused() -> None:
    with pytest.raises(RuntimeError, match="--device cuda given but CUDA is not available"):
        Ranks("cuda")


def test_mean_logs_divides_the_sums_by_the_count(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    logs = mean_logs({"loss": 6.0, "kd": 1.5}, 3, Ranks("cpu"))
    assert logs == pytest.approx({"train/kd": 0.5, "train/loss": 2.0})
    assert list(logs) == ["train/kd", "train/loss"]
