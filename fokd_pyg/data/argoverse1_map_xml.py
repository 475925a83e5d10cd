"""The Argoverse 1 HD vector map's XML, parsed into a
:class:`~fokd_pyg.data.argoverse1_vector_map.VectorMap`.

Argoverse 1 ships its map in ``map_files/``, one set of files per city (``PIT`` = city id
10314, ``MIA`` = 10316):

* ``pruned_argoverse_{CITY}_{ID}_vector_map.xml``: the lane graph, read here. An
  OpenStreetMap-like document whose root holds ``<node id x y [height]>`` elements (the
  centreline vertices, city frame, metres) and ``<way lane_id>`` elements (one lane
  segment each) with ordered ``<nd ref>`` children (its centreline in driving order) and
  ``<tag k v>`` children: ``has_traffic_control``, ``is_intersection`` (``True`` /
  ``False``), ``turn_direction`` (``LEFT`` / ``RIGHT`` / ``NONE``), ``l_neighbor_id``,
  ``r_neighbor_id`` (a lane id or ``None``) and any number of ``predecessor`` /
  ``successor`` tags (one lane id each).
* ``{CITY}_{ID}_tableidx_to_laneid_map.json``: ``{"0": lane_id, ...}``, the order of the
  rows of ``{CITY}_{ID}_halluc_bbox_table.npy`` (per-lane bounding boxes of the lane
  polygons that the official API hallucinates from the centrelines). When the json is
  present, lanes are numbered in its order, which is the order in which the official
  API's box search, and hence the Argoverse 1 mini preprocessing, lists them; otherwise
  in document order. The bbox table itself is not needed (see
  :meth:`~fokd_pyg.data.argoverse1_vector_map.VectorMap.lanes_in_box`).
* ``{CITY}_{ID}_driveable_area_mat_*.npy``, ``{CITY}_{ID}_ground_height_mat_*.npy`` and
  ``{CITY}_{ID}_npyimage_to_city_se2_*.npy``: rasters (drivable area, ground height) and
  the SE(2) from city to raster coordinates. Scenes have no field for them; not read.

Bad input. Lanes that cannot be used are skipped, and references that cannot be
resolved are dropped; each kind of problem raises one :class:`MapWarning` per file that
names the file and the lane ids concerned:

* a way without a numeric ``lane_id``, a duplicate ``lane_id``;
* a lane with no centreline (no ``<nd>``), fewer than two distinct vertices, a
  reference to an unknown node or to a node with a non-numeric coordinate;
* a lane whose ``has_traffic_control`` / ``is_intersection`` / ``turn_direction`` tag is
  missing or has a value outside the ones listed above;
* a predecessor, successor or neighbour id that is not a number or names no (usable)
  lane of the file: that relation is dropped, the lane is kept.

Consecutive duplicate vertices of a centreline are merged (a zero-length segment is no
valid lane segment). A file that is not well-formed XML raises :class:`MapError`; a
missing file raises :class:`MapNotFoundError` naming the city and the expected path.
"""

from __future__ import annotations

import json
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.data.argoverse1_vector_map import MapError, MapNotFoundError, MapWarning, VectorMap
from fokd_pyg.scene import TurnDirection

__all__ = ["parse_vector_map"]

_TURNS = {"NONE": TurnDirection.NONE, "LEFT": TurnDirection.LEFT, "RIGHT": TurnDirection.RIGHT}
_BOOLS = {"True": True, "False": False}
_ALLOWED: dict[str, dict[str, Any]] = {
    "has_traffic_control": _BOOLS,
    "is_intersection": _BOOLS,
    "turn_direction": _TURNS,
}
_FLAG_TAGS = tuple(_ALLOWED)
#: How many lane ids a warning lists before it says "..."
_LIST = 8


@dataclass
class _Way:
    lane_id: int
    refs: list[str]
    tags: dict[str, str]
    links: dict[str, list[str]]


class _Problems:
    """Problems of one file, reported as one warning per kind."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.kinds: dict[str, list[str]] = {}

    def add(self, kind: str, what: str) -> None:
        self.kinds.setdefault(kind, []).append(what)

    def warn(self) -> None:
        for kind, items in self.kinds.items():
            shown = ", ".join(items[:_LIST]) + (", ..." if len(items) > _LIST else "")
            warnings.warn(
                f"Argoverse 1 map {self.path}: {kind} ({len(items)}): {shown}",
                MapWarning,
                stacklevel=2,
            )


def _read_xml(path: Path, problems: _Problems) -> tuple[dict[str, tuple[str, str]], list[_Way]]:
    """Nodes ``id -> (x text, y text)`` and ways, streamed with ``iterparse``."""
    nodes: dict[str, tuple[str, str]] = {}
    ways: list[_Way] = []
    try:
        context = ET.iterparse(os.fspath(path), events=("start", "end"))
        _, root = next(context)
        for event, elem in context:
            if event != "end":
                continue
            if elem.tag == "node":
                attrib = elem.attrib
                node_id = attrib.get("id", "").strip()
                nodes[node_id] = (attrib.get("x", ""), attrib.get("y", ""))
            elif elem.tag == "way":
                text = elem.attrib.get("lane_id", "")
                try:
                    lane_id = int(text)
                except ValueError:
                    problems.add("ways without a numeric lane_id, skipped", repr(text))
                    root.clear()
                    continue
                refs: list[str] = []
                tags: dict[str, str] = {}
                links: dict[str, list[str]] = {"predecessor": [], "successor": []}
                for child in elem:
                    if child.tag == "nd":
                        refs.append(child.attrib.get("ref", "").strip())
                    elif child.tag == "tag":
                        k, v = child.attrib.get("k", ""), child.attrib.get("v", "").strip()
                        if k in links:
                            links[k].append(v)
                        else:
                            tags[k] = v
                ways.append(_Way(lane_id, refs, tags, links))
            else:
                continue
            root.clear()  # ways and nodes are kept as plain data: free the elements
    except ET.ParseError as exc:
        raise MapError(f"Argoverse 1 map {path}: not well-formed XML: {exc}") from exc
    except StopIteration:
        raise MapError(f"Argoverse 1 map {path}: empty file") from None
    return nodes, ways


def _lane_order(ways: list[_Way], table: Path | None) -> list[int]:
    """Positions into ``ways``: in the json table's order when given, else file order."""
    if table is None:
        return list(range(len(ways)))
    try:
        rows = json.loads(table.read_text(encoding="utf-8"))
        ranked = sorted((int(k), int(v)) for k, v in rows.items())
    except (OSError, ValueError, AttributeError, TypeError) as exc:
        raise MapError(f"Argoverse 1 lane table {table}: unreadable ({exc})") from exc
    position = {w.lane_id: i for i, w in enumerate(ways)}
    order = [position.pop(lane_id) for _, lane_id in ranked if lane_id in position]
    return order + sorted(position.values())


def _int_or_none(text: str) -> int | None:
    return None if text == "None" else int(text)


def parse_vector_map(
    path: str | os.PathLike[str], city: str = "", table: str | os.PathLike[str] | None = None
) -> VectorMap:
    """Parse one ``pruned_argoverse_*_vector_map.xml`` (no caching; see the module docstring).

    Args:
        path: the XML file.
        city: city name recorded in the map.
        table: optional ``*_tableidx_to_laneid_map.json`` giving the lane order.

    Raises:
        MapNotFoundError: the file does not exist.
        MapError: the file is not well-formed XML, or the table is unreadable.
    """
    path = Path(path)
    if not path.is_file():
        raise MapNotFoundError(f"Argoverse 1 map not found: {path}")
    problems = _Problems(path)
    nodes, ways = _read_xml(path, problems)

    coords: dict[str, np.ndarray | None] = {}

    def node_xy(ref: str) -> np.ndarray | None:
        if ref not in coords:
            xy = nodes[ref]
            try:
                value = np.array([float(xy[0]), float(xy[1])], np.float64)
            except ValueError:
                value = None
            coords[ref] = value if value is not None and np.isfinite(value).all() else None
        return coords[ref]

    lines: list[np.ndarray] = []
    kept: list[_Way] = []
    flags: list[tuple[int, bool, bool]] = []
    seen: set[int] = set()
    order = _lane_order(ways, Path(table) if table is not None else None)
    for position in order:
        way = ways[position]
        lid = way.lane_id
        if lid in seen:
            problems.add("duplicate lane ids, later ways skipped", str(lid))
            continue
        if not way.refs:
            problems.add("lanes with no centreline, skipped", str(lid))
            continue
        unknown = [r for r in way.refs if r not in nodes]
        if unknown:
            problems.add("lanes naming unknown nodes, skipped", f"{lid} (node {unknown[0]})")
            continue
        pts = [node_xy(r) for r in way.refs]
        bad = [r for r, p in zip(way.refs, pts) if p is None]
        if bad:
            problems.add(
                "lanes with a non-numeric node coordinate, skipped", f"{lid} (node {bad[0]})"
            )
            continue
        line = np.stack([p for p in pts if p is not None])
        keep = np.r_[True, (np.diff(line, axis=0) != 0).any(axis=1)]
        line = line[keep]
        if line.shape[0] < 2:
            problems.add("lanes with fewer than two distinct vertices, skipped", str(lid))
            continue
        values = {k: way.tags.get(k) for k in _FLAG_TAGS}
        bad_tag = next((k for k, v in values.items() if v not in _ALLOWED[k]), None)
        if bad_tag is not None:
            problems.add(
                "lanes with a missing or bad tag, skipped", f"{lid} ({bad_tag}={values[bad_tag]!r})"
            )
            continue
        seen.add(lid)
        kept.append(way)
        lines.append(line)
        flags.append(
            (
                int(_TURNS[str(values["turn_direction"])]),
                _BOOLS[str(values["is_intersection"])],
                _BOOLS[str(values["has_traffic_control"])],
            )
        )

    index = {w.lane_id: k for k, w in enumerate(kept)}

    def resolve(way: _Way, rel: str, text: str) -> int | None:
        try:
            target = _int_or_none(text)
        except ValueError:
            problems.add(f"non-numeric {rel} ids, dropped", f"{way.lane_id} ({rel} {text!r})")
            return None
        if target is None:
            return None
        if target not in index:
            problems.add(
                f"{rel} ids naming no lane of the map, dropped", f"{way.lane_id} ({rel} {target})"
            )
            return None
        return index[target]

    num = len(kept)
    side = {
        "l_neighbor_id": np.full(num, -1, np.int64),
        "r_neighbor_id": np.full(num, -1, np.int64),
    }
    csr: dict[str, tuple[list[int], list[int]]] = {"predecessor": ([0], []), "successor": ([0], [])}
    for k, way in enumerate(kept):
        for rel, arr in side.items():
            target = resolve(way, rel, way.tags.get(rel, "None"))
            if target is not None:
                arr[k] = target
        for rel, (ptr, items) in csr.items():
            for text in way.links[rel]:
                target = resolve(way, rel, text)
                if target is not None:
                    items.append(target)
            ptr.append(len(items))
    problems.warn()

    sizes = np.array([line.shape[0] for line in lines], np.int64)
    flag_arr = np.array(flags, np.int64).reshape(num, 3)
    return VectorMap(
        city=city,
        path=path,
        lane_ids=np.array([w.lane_id for w in kept], np.int64),
        points=np.concatenate(lines) if lines else np.zeros((0, 2), np.float64),
        point_ptr=np.r_[0, np.cumsum(sizes)].astype(np.int64),
        turn_direction=flag_arr[:, 0].copy(),
        is_intersection=flag_arr[:, 1].astype(bool),
        traffic_control=flag_arr[:, 2].astype(bool),
        left=side["l_neighbor_id"],
        right=side["r_neighbor_id"],
        successor_ptr=np.array(csr["successor"][0], np.int64),
        successors=np.array(csr["successor"][1], np.int64),
        predecessor_ptr=np.array(csr["predecessor"][0], np.int64),
        predecessors=np.array(csr["predecessor"][1], np.int64),
    )
