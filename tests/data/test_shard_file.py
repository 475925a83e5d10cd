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


def test_the_mapping_is_found_behind_empty_records_and_small_tensors_are_copied(
    tmp_path: Path,
) -> None:
    """The first records are an empty storage and stored strings, not packed data: the
    mapping's start is still found, and what is no packed data is copied off the map."""
    data = torch.arange(12.0).view(6, 2)
    fields = [
        {"attr": "names", "text": torch.zeros(0, dtype=torch.uint8), "text_ptr": torch.zeros(3)},
        {"attr": "ids", "ints": torch.tensor([4, 5])},
        {"attr": "x", "data": data, "ptr": torch.tensor([0, 2, 6]), "present": None},
        {"attr": "flags", "data": data[:1].clone(), "present": torch.tensor([True, False])},
    ]
    path = tmp_path / "t.pt"
    torch.save({"fields": fields}, path)
    loaded = torch.load(path, mmap=True, weights_only=True)
    mapped = {
        int(t.untyped_storage().data_ptr())
        for e in loaded["fields"]
        for t in e.values()
        if isinstance(t, torch.Tensor) and t.numel()
    }
    backed = file_backed(loaded, path)
    x = backed["fields"][2]["data"]
    assert torch.equal(x.narrow(0, 2, 4), data[2:])
    for entry in backed["fields"]:
        for key, value in entry.items():
            if isinstance(value, torch.Tensor) and value.numel():
                assert int(value.untyped_storage().data_ptr()) not in mapped, (entry["attr"], key)
