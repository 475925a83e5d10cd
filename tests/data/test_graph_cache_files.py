"""Tests for fokd_pyg/data/graph_cache_files.py: reading one shard file against its
manifest entry (sizes, checksums, graph counts)."""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import pytest
import torch

from fokd_pyg.data.graph_cache_files import read_shard
from fokd_pyg.data.registry import open_source
from fokd_pyg.data.shard_build import build_encoded_shard


def _shard(tmp_path: Path) -> tuple[Path, dict]:
    source = open_source("synthetic:scenes=3")
    buffer = io.BytesIO()
    torch.save(build_encoded_shard([source[i] for i in range(3)]), buffer)
    payload = buffer.getvalue()
    path = tmp_path / "shard-00000.pt"
    path.write_bytes(payload)
    entry = {"bytes": len(payload), "sha1": hashlib.sha1(payload).hexdigest(), "count": 3}
    return path, entry


def test_a_shard_reads_as_its_graphs_and_is_checked_against_its_entry(tmp_path: Path) -> None:
    path, entry = _shard(tmp_path)
    graphs = read_shard(path, entry)
    assert len(graphs) == 3 and graphs[2]["agent"].num_nodes > 0
    assert len(read_shard(path, entry, mapped=True)) == 3
    with pytest.raises(ValueError, match="bytes, manifest says"):
        read_shard(path, {**entry, "bytes": entry["bytes"] + 1})
    with pytest.raises(ValueError, match="3 graphs, manifest says 4"):
        read_shard(path, {**entry, "count": 4})
    wrong = {**entry, "sha1": "0" * 40}
    with pytest.raises(ValueError, match="checksum mismatch"):
        read_shard(path, wrong)
    assert len(read_shard(path, wrong, verify=False)) == 3  # a shard just written
