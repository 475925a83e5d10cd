"""Shard codec of the graph cache: many :class:`~fokd_pyg.graph.SceneGraph` s as one
plain dict of tensors (``torch.load(weights_only=True)``-safe).

For every (store, attribute) the graphs' tensors are concatenated along their PyG
``__cat_dim__`` with offsets ``ptr [n + 1]`` (a few hundred tensors per shard instead of
tens of thousands); int64 tensors whose values fit are stored as int32 and widened on
load. The per-graph values that are no tensors are stored as tensors too where they can
be (:func:`pack_values`: ints as one ``int64 [n]``, strings as their UTF-8 bytes with
offsets), and a field every graph has stores no presence flags: ``torch.load`` unpickles
every Python object of a file one by one, and a shard of 256 graphs then holds some 40
objects per field instead of several hundred. A decoded field's ``data`` is a tensor or
anything with its ``shape`` and ``narrow`` (a :class:`~fokd_pyg.data.shard_file.FileTensor`,
read from the shard file on access).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from torch import Tensor

from fokd_pyg.graph import SceneGraph

__all__ = [
    "SCHEMA_VERSION",
    "SHARD_FORMAT",
    "DecodedShard",
    "decode_shard",
    "encode_shard",
    "pack_field",
    "pack_values",
    "unpack_values",
]

#: Bump whenever the graph schema or the shard format changes: old caches are not read.
SCHEMA_VERSION = 4
SHARD_FORMAT = "fokd_pyg.scene_graph_shard"
_INT32 = torch.iinfo(torch.int32)
_INT64 = torch.iinfo(torch.int64)
StoreKey = str | tuple[str, str, str] | None  # node type, edge type, or None (global)


def _stores(graph: SceneGraph) -> Iterator[tuple[StoreKey, Any]]:
    yield None, graph._global_store
    yield from ((store._key, store) for store in graph.node_stores)
    yield from ((store._key, store) for store in graph.edge_stores)


def encode_shard(graphs: list[SceneGraph]) -> dict[str, Any]:
    """Pack graphs into a plain dict of tensors, strings and ints (see the module doc)."""
    fields: dict[tuple[StoreKey, str], list[Any]] = {}
    for i, graph in enumerate(graphs):
        for store_key, store in _stores(graph):
            for attr, value in store.items():
                fields.setdefault((store_key, attr), [None] * len(graphs))[i] = value
    packed = []
    for (store_key, attr), values in fields.items():
        entry: dict[str, Any] = {"store": store_key, "attr": attr}
        tensors = [v for v in values if isinstance(v, Tensor)]
        if not tensors:
            entry.update(pack_values(values))
        elif len(tensors) != len([v for v in values if v is not None]):
            raise TypeError(f"attribute {attr!r} of {store_key!r} mixes tensors and values")
        else:
            entry.update(_pack_tensors(graphs, store_key, attr, values))
        packed.append(entry)
    return {
        "format": SHARD_FORMAT,
        "schema": SCHEMA_VERSION,
        "count": len(graphs),
        "fields": packed,
    }


def _pack_tensors(
    graphs: list[SceneGraph], store_key: StoreKey, attr: str, values: list[Tensor | None]
) -> dict[str, Any]:
    i = next(j for j, v in enumerate(values) if v is not None)
    first = values[i]
    assert first is not None
    dim = graphs[i].__cat_dim__(attr, first, graphs[i][store_key] if store_key else None)
    dim = dim + first.dim() if isinstance(dim, int) and dim < 0 else dim
    present = [v is not None for v in values]
    same = all(
        v.dim() == first.dim() > 0
        and v.dtype == first.dtype
        and v.shape[:dim] + v.shape[dim + 1 :] == first.shape[:dim] + first.shape[dim + 1 :]
        for v in values
        if v is not None
    )
    if not isinstance(dim, int) or not same:  # ragged: keep one tensor per graph
        return {"tensors": values}
    present_values = [v for v in values if v is not None]
    sizes = [v.shape[dim] if v is not None else 0 for v in values]
    return pack_field(torch.cat(present_values, dim=dim), dim, sizes, present)


def pack_field(data: Tensor, dim: int, sizes: list[int], present: list[bool]) -> dict[str, Any]:
    """The stored form of one (store, attribute) of a shard: the graphs' tensors already
    concatenated along ``dim`` into ``data``, graph ``i`` holding ``sizes[i]`` entries
    (0 where ``present[i]`` is False); int64 narrowed to int32 where the values fit."""
    dtype = str(data.dtype).removeprefix("torch.")
    if data.dtype == torch.int64:
        low, high = torch.aminmax(data) if data.numel() else (torch.tensor(0), torch.tensor(0))
        if _INT32.min <= low and high <= _INT32.max:
            data = data.to(torch.int32)
    ptr = torch.zeros(len(sizes) + 1, dtype=torch.int64)
    ptr[1:] = torch.tensor(sizes, dtype=torch.int64).cumsum(0)
    flags = None if all(present) else torch.tensor(present, dtype=torch.bool)
    return {"data": data, "dim": dim, "dtype": dtype, "ptr": ptr, "present": flags}


def pack_values(values: list[Any]) -> dict[str, Any]:
    """The stored form of one attribute's per-graph values that are no tensors: ints
    (within int64) as ``{"ints": int64 [n]}``, strings as ``{"text": uint8 [bytes],
    "text_ptr": int64 [n + 1]}`` (UTF-8, graph ``i``'s string at ``text_ptr[i]:text_ptr[i
    + 1]``), anything else (``None`` among them, floats, mixed kinds) as ``{"items":
    values}``. :func:`unpack_values` inverts it."""
    if values and all(type(v) is int and _INT64.min <= v <= _INT64.max for v in values):
        return {"ints": torch.tensor(values, dtype=torch.int64)}
    if values and all(type(v) is str for v in values):
        encoded = [v.encode() for v in values]
        ptr = torch.zeros(len(values) + 1, dtype=torch.int64)
        ptr[1:] = torch.tensor([len(b) for b in encoded], dtype=torch.int64).cumsum(0)
        raw = b"".join(encoded)
        text = (
            torch.frombuffer(bytearray(raw), dtype=torch.uint8)
            if raw
            else torch.empty(0, dtype=torch.uint8)
        )
        return {"text": text, "text_ptr": ptr}
    return {"items": values}


def unpack_values(entry: dict[str, Any]) -> list[Any] | None:
    """The per-graph values of a field stored by :func:`pack_values` (None when the
    field holds tensors instead)."""
    if "ints" in entry:
        return entry["ints"].tolist()
    if "text" in entry:
        raw = entry["text"].numpy().tobytes()
        ptr = entry["text_ptr"].tolist()
        return [raw[a:b].decode() for a, b in zip(ptr[:-1], ptr[1:], strict=True)]
    return entry.get("items")


def decode_shard(shard: dict[str, Any], source: str = "<shard>") -> DecodedShard:
    """Inverse of :func:`encode_shard`: a sequence of the shard's graphs.

    Raises:
        ValueError: naming ``source`` when the dict is not a shard of this schema.
    """
    if not isinstance(shard, dict) or shard.get("format") != SHARD_FORMAT:
        raise ValueError(f"{source}: not a scene-graph shard")
    if shard.get("schema") != SCHEMA_VERSION:
        raise ValueError(f"{source}: schema {shard.get('schema')}, expected {SCHEMA_VERSION}")
    count = int(shard["count"])
    fields = []
    for entry in shard["fields"]:
        entry = dict(entry)
        if "data" in entry:
            entry["dtype"] = getattr(torch, str(entry["dtype"]), None)
            if not isinstance(entry["dtype"], torch.dtype):
                raise ValueError(f"{source}: bad dtype for {entry['attr']!r}")
            ptr = entry["ptr"] = entry["ptr"].tolist()
            if len(ptr) != count + 1 or ptr[-1] != entry["data"].shape[entry["dim"]]:
                raise ValueError(f"{source}: offsets of {entry['attr']!r} do not match its data")
            flags = entry["present"]
            entry["present"] = [True] * count if flags is None else flags.tolist()
            if len(entry["present"]) != count:
                raise ValueError(f"{source}: {entry['attr']!r} has the wrong number of flags")
        else:
            if "tensors" not in entry:
                entry = {
                    "store": entry["store"],
                    "attr": entry["attr"],
                    "items": unpack_values(entry),
                }
            if len(entry.get("items", entry.get("tensors")) or []) != count:
                raise ValueError(f"{source}: {entry['attr']!r} has the wrong number of graphs")
        fields.append(entry)
    return DecodedShard(fields, count)


class DecodedShard:
    """The graphs of one loaded shard; ``shard[i]`` rebuilds graph ``i`` as fresh tensors."""

    def __init__(self, fields: list[dict[str, Any]], count: int) -> None:
        self.fields, self.count = fields, count

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, i: int) -> SceneGraph:
        graph = SceneGraph()
        for entry in self.fields:
            if "data" in entry:
                if not entry["present"][i]:
                    continue
                start, stop = entry["ptr"][i], entry["ptr"][i + 1]
                chunk = entry["data"].narrow(entry["dim"], start, stop - start)
                value: Any = chunk.to(entry["dtype"], copy=True)
            else:
                value = entry["tensors" if "tensors" in entry else "items"][i]
                if value is None:
                    continue
                value = value.clone() if isinstance(value, Tensor) else value
            store_key = entry["store"]
            setattr(graph if store_key is None else graph[store_key], entry["attr"], value)
        return graph
