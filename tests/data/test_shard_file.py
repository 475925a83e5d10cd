"""Tests for fokd_pyg/data/shard_file.py: tensors of a saved shard read from the file
(``pread``) instead of kept mapped."""

from __future__ import annotations

from pathlib import Path

import torch

from fokd_pyg.data.shard_file import file_backed


def test_file_tensor_slices_equal_tensor_narrow(tmp_path: Path) -> None:
    tensors = {
        "a": torch.arange(24, dtype=torch.int32).view(4, 6),
        "b": torch.randn(5, 3, 2),
        "c": torch.arange(2 * 7).view(2, 7),
        "empty": torch.zeros(0, 2),
    }
    fields = [{"attr": k, "data": v} for k, v in tensors.items()]
    path = tmp_path / "t.pt"
    torch.save({"fields": fields}, path)
    backed = file_backed(torch.load(path, mmap=True, weights_only=True), path)
    for entry, (name, want) in zip(backed["fields"], tensors.items()):
        got = entry["data"]
        assert tuple(got.shape) == tuple(want.shape), name
        for dim in range(want.dim()):
            for start, length in [(0, 1), (1, want.shape[dim] - 1), (0, 0)]:
                if length >= 0 and start + length <= want.shape[dim]:
                    narrow = got.narrow(dim, start, length)
                    assert torch.equal(narrow, want.narrow(dim, start, length)), (name, dim)
