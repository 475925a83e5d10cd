"""The process group of a run: one process, or DistributedDataParallel under ``torchrun``."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist

__all__ = ["Ranks", "ShardedEval", "mean_logs"]


class Ranks:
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


class ShardedEval(torch.utils.data.Sampler):
    """Indices ``rank, rank + world, ...`` without padding (exact reduced metrics)."""

    def __init__(self, size: int, rank: int, world: int) -> None:
        self.indices = list(range(rank, size, world))

    def __iter__(self):  # type: ignore[override]
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def mean_logs(sums: dict[str, float], count: int, ranks: Ranks) -> dict[str, float]:
    keys = sorted(sums)
    values = torch.tensor([sums[k] for k in keys] + [float(count)], dtype=torch.float64)
    if ranks.world > 1:
        dist.all_reduce(values)
    return {f"train/{k}": float(v / values[-1]) for k, v in zip(keys, values[:-1])}
