"""Tests for fokd_pyg/distill/cache_integrity.py: the chunked checksum and NaN scan."""

from __future__ import annotations

import math

import torch

from fokd_pyg.distill import cache_integrity
from fokd_pyg.distill.cache_integrity import flat_chunks, non_finite_field, tensors_digest


def test_chunks_cover_the_tensor_in_order() -> None:
    value = torch.arange(10.0).view(2, 5)
    chunks = list(flat_chunks(value, size=4))
    assert [c.numel() for c in chunks] == [4, 4, 2]
    assert torch.equal(torch.cat(chunks), value.reshape(-1))


def test_digest_changes_with_a_byte_a_name_or_a_shape_not_with_the_chunk_size(
    monkeypatch,  # type: ignore[no-untyped-def]
) -> None:
    fields = {"a": torch.arange(12.0), "b": torch.ones(3, 2, dtype=torch.float16)}
    ptr = torch.tensor([0, 2, 3])
    digest = tensors_digest(fields, ptr)
    assert digest == tensors_digest(dict(reversed(list(fields.items()))), ptr)  # sorted
    changed = {**fields, "a": fields["a"].clone()}
    changed["a"][5] += 1e-3
    assert tensors_digest(changed, ptr) != digest
    assert tensors_digest({"c": fields["a"], "b": fields["b"]}, ptr) != digest
    assert tensors_digest({**fields, "a": fields["a"].view(3, 4)}, ptr) != digest
    monkeypatch.setattr(cache_integrity, "CHUNK", 5)  # read in other pieces: same digest
    assert tensors_digest(fields, ptr) == digest


def test_the_first_non_finite_float_field_is_named() -> None:
    fields = {"b": torch.zeros(4), "a": torch.ones(3), "i": torch.arange(3)}
    assert non_finite_field(fields) is None
    fields["b"][2] = math.inf
    assert non_finite_field(fields) == "b"
    fields["a"][0] = math.nan
    assert non_finite_field(fields) == "a"  # in sorted order
