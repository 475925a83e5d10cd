"""Tests for fokd_pyg/data/shard_codec.py: graphs packed into one weights-only dict and
back (round trips, int32 storage, offsets), and shards refused naming their source."""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import Any

import pytest
import torch

from fokd_pyg.data.registry import open_source
from fokd_pyg.data.shard_codec import (
    SCHEMA_VERSION,
    SHARD_FORMAT,
    decode_shard,
    encode_shard,
    pack_values,
    unpack_values,
)
from fokd_pyg.graph import SceneGraph, build_graph
from fokd_pyg.scene import Scene

SameGraph = Callable[[SceneGraph, SceneGraph], None]


def _roundtrip(obj: Any) -> Any:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    buffer.seek(0)
    return buffer


@pytest.fixture(scope="module")
def graphs() -> list[SceneGraph]:
    """The three scenes of ``synthetic:scenes=3`` as graphs."""
    source = open_source("synthetic:scenes=3")
    return [build_graph(source[i]) for i in range(len(source))]


def _entry(shard: dict[str, Any], store: Any, attr: str) -> dict[str, Any]:
    return next(e for e in shard["fields"] if e["store"] == store and e["attr"] == attr)


def test_shard_codec_keeps_ragged_shapes_and_missing_attrs(
    random_scene: Callable[..., Scene], assert_same_graph: SameGraph
) -> None:
    graphs = [build_graph(random_scene(1)), build_graph(random_scene(2, t_obs=6, t_fut=5))]
    graphs[1].extra = torch.arange(3)  # only in the second graph
    for graph, value in zip(graphs, (2**40, -5), strict=True):
        graph["agent"].big = torch.tensor([value])  # too wide for the int32 storage
    shard = encode_shard(graphs)
    decoded = decode_shard(torch.load(_roundtrip(shard), weights_only=True))
    assert len(decoded) == 2
    for i, graph in enumerate(graphs):
        assert_same_graph(decoded[i], graph)
    with pytest.raises(ValueError, match="my.pt: not a scene-graph shard"):
        decode_shard({"format": "other"}, "my.pt")


def test_synthetic_graphs_round_trip_through_a_weights_only_file(
    graphs: list[SceneGraph], assert_same_graph: SameGraph
) -> None:
    shard = encode_shard(graphs)
    assert (shard["format"], shard["schema"], shard["count"]) == (SHARD_FORMAT, SCHEMA_VERSION, 3)
    decoded = decode_shard(torch.load(_roundtrip(shard), weights_only=True), "s.pt")
    assert len(decoded) == 3
    for i, graph in enumerate(graphs):
        assert_same_graph(decoded[i], graph)
    assert [decoded[i].scene_id for i in range(3)] == [g.scene_id for g in graphs]


def test_tensors_are_concatenated_with_offsets_and_narrowed_to_int32(
    graphs: list[SceneGraph],
) -> None:
    shard = encode_shard(graphs)
    counts = [g["agent"].num_nodes for g in graphs]
    x = _entry(shard, "agent", "x")
    assert x["dim"] == 0 and x["data"].shape[0] == sum(counts)
    assert x["ptr"].tolist() == [0, counts[0], counts[0] + counts[1], sum(counts)]
    edges = _entry(shard, ("lane", "to", "agent"), "edge_index")
    assert edges["dim"] == 1 and edges["dtype"] == "int64"
    assert edges["data"].dtype == torch.int32  # fits: stored narrow, widened on load
    assert decode_shard(shard)[1]["lane", "to", "agent"].edge_index.dtype == torch.int64
    assert unpack_values(_entry(shard, None, "scene_id")) == [g.scene_id for g in graphs]
    assert x["present"] is None  # every graph has it: no flags stored


def test_values_that_are_no_tensors_are_stored_as_tensors_where_they_can_be() -> None:
    ints = pack_values([3, 0, -7])
    assert set(ints) == {"ints"} and ints["ints"].dtype == torch.int64
    text = pack_values(["av1-7", "", "straße/ü"])
    assert set(text) == {"text", "text_ptr"} and text["text"].dtype == torch.uint8
    assert text["text_ptr"].tolist() == [0, 5, 5, 5 + len("straße/ü".encode())]
    for values in ([3, 0, -7], ["av1-7", "", "straße/ü"], ["", ""], [True, False], [1, None],
                   [2**70, 1], [1.5, 2.0], [1, "a"], []):  # fmt: skip
        stored = pack_values(values)
        loaded = torch.load(_roundtrip(stored), weights_only=True)
        assert unpack_values(loaded) == values and [type(v) for v in unpack_values(loaded)] == [
            type(v) for v in values
        ]
    assert set(pack_values([True, False])) == {"items"}  # bools stay bools
    assert set(pack_values([2**70, 1])) == {"items"}  # beyond int64


def test_a_shard_holds_no_python_object_per_graph(random_scene: Callable[..., Scene]) -> None:
    """``torch.load`` unpickles Python objects one by one: their number must not grow with
    the graphs (only tensors do), and a field some graphs lack stores one flag tensor."""

    def python_objects(x: Any) -> int:
        if isinstance(x, dict):
            return 1 + sum(python_objects(k) + python_objects(v) for k, v in x.items())
        if isinstance(x, list | tuple):
            return 1 + sum(python_objects(v) for v in x)
        return 0 if isinstance(x, torch.Tensor) else 1

    few = [build_graph(random_scene(seed)) for seed in range(3)]
    many = [build_graph(random_scene(seed)) for seed in range(30)]
    assert python_objects(encode_shard(few)) == python_objects(encode_shard(many))
    some = [g.clone() for g in few]
    some[1].extra = torch.arange(2)
    flags = _entry(encode_shard(some), None, "extra")["present"]
    assert flags.dtype == torch.bool and flags.tolist() == [False, True, False]


def test_decoded_graphs_are_fresh_copies(graphs: list[SceneGraph]) -> None:
    decoded = decode_shard(encode_shard(graphs))
    first = decoded[0]
    want = first["agent"].x.clone()
    first["agent"].x.add_(5.0)
    assert torch.equal(decoded[0]["agent"].x, want)


def test_a_value_that_is_a_tensor_in_one_graph_only_is_refused(graphs: list[SceneGraph]) -> None:
    a, b = graphs[0].clone(), graphs[1].clone()
    a.note, b.note = torch.ones(1), "text"
    with pytest.raises(TypeError, match="attribute 'note' of None mixes tensors and values"):
        encode_shard([a, b])


def _damaged(shard: dict[str, Any], change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    copy = {**shard, "fields": [dict(e) for e in shard["fields"]]}
    change(copy)
    return copy


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: s.update(schema=SCHEMA_VERSION - 1), f"schema {SCHEMA_VERSION - 1}, expected"),
        (lambda s: s.pop("format"), "not a scene-graph shard"),
        (lambda s: _entry(s, "agent", "x").update(dtype="complex512"), "bad dtype for 'x'"),
        (
            lambda s: _entry(s, "agent", "x").update(ptr=torch.tensor([0, 1, 2, 3])),
            "offsets of 'x' do not match its data",
        ),
        (lambda s: s.update(count=4), "('\\w+' has the wrong number|offsets of '\\w+' do not)"),
        (
            lambda s: _entry(s, None, "scene_id").update(text_ptr=torch.tensor([0, 1])),
            "'scene_id' has the wrong number of graphs",
        ),
    ],
    ids=["old-schema", "no-format", "bad-dtype", "bad-offsets", "bad-count", "short-items"],
)
def test_a_damaged_shard_is_refused_naming_its_source(
    graphs: list[SceneGraph], change: Callable[[dict[str, Any]], None], message: str
) -> None:
    shard = _damaged(encode_shard(graphs), change)
    with pytest.raises(ValueError, match=f"^cache/shard-00007.pt: {message}"):
        decode_shard(shard, "cache/shard-00007.pt")
