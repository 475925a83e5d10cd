"""Source specs on the command line: ``KIND[:ARG]`` -> a :class:`SceneSource`.

==================  ==========================================================
spec                source
==================  ==========================================================
``synthetic``       the procedural town; ``synthetic:scenes=200,seed=1,timing=av2``
``av1-mini:SPLIT``  Argoverse 1 mini, ``train``/``val`` or a path to its ``.npz``
``av1-csv:DIR``     raw Argoverse 1 forecasting CSVs (tracks only)
``av1:DIR``         raw Argoverse 1 forecasting CSVs with lanes from the HD vector map
``av2:DIR``         Argoverse 2 scenario folders (parquet + map json)
``scenes:DIR``      a folder written by ``fokd data synth`` (a bare folder works too)
==================  ==========================================================

Any spec may end in a Python slice of its scenes, ``SPEC[START:STOP]``
(:class:`~fokd_pyg.data.source.SceneRange`): ``av1-mini:train[:3052]`` and
``av1-mini:train[3052:]`` split the training scenes into a training and a tuning part.

:func:`check_source` checks a spec without opening it (kind, argument, parameter names,
and whether its scenes have the lane nodes a map model reads: :data:`LANES`).
"""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path
from typing import Any

from fokd_pyg.data.source import SceneRange, SceneSource

__all__ = ["LANES", "SOURCES", "check_source", "open_source", "parse_params", "split_range"]

#: spec kind -> (module, class); imported lazily so optional extras stay optional.
SOURCES: dict[str, tuple[str, str]] = {
    "synthetic": ("fokd_pyg.data.synthetic", "SyntheticTown"),
    "av1-mini": ("fokd_pyg.data.argoverse1", "Argoverse1Mini"),
    "av1-csv": ("fokd_pyg.data.argoverse1_csv", "Argoverse1CSV"),
    "av1": ("fokd_pyg.data.argoverse1_raw", "Argoverse1"),
    "av2": ("fokd_pyg.data.argoverse2", "Argoverse2"),
    "scenes": ("fokd_pyg.data.scene_files", "SceneFiles"),
}

#: spec kind -> whether its scenes carry lane nodes: True (always), False (never: tracks
#: only), None (it depends on the files).
LANES: dict[str, bool | None] = {
    "synthetic": True,
    "av1-mini": True,
    "av1-csv": False,
    "av1": True,
    "av2": True,
    "scenes": None,
}


def _value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def parse_params(text: str) -> dict[str, Any]:
    """``"a=1,b=x"`` -> ``{"a": 1, "b": "x"}`` (ints, floats and booleans converted)."""
    params: dict[str, Any] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"bad source parameter {item!r}: expected KEY=VALUE")
        params[key.strip().replace("-", "_")] = _value(value.strip())
    return params


_RANGE = re.compile(r"^(?P<spec>.+)\[(?P<start>-?\d*):(?P<stop>-?\d*)\]$")


def split_range(spec: str) -> tuple[str, int | None, int | None] | None:
    """``(spec, start, stop)`` of a spec ending in ``[START:STOP]`` (empty bounds are
    None), or None when it has no such suffix."""
    match = _RANGE.match(spec.strip())
    if match is None:
        return None
    start, stop = match["start"], match["stop"]
    return match["spec"], int(start) if start else None, int(stop) if stop else None


def _kind_and_arg(spec: str) -> tuple[str, str]:
    kind, _, arg = spec.partition(":")
    if kind not in SOURCES:
        if Path(spec).is_dir():
            return "scenes", spec
        raise ValueError(f"unknown data source {spec!r}; kinds: {', '.join(SOURCES)}")
    return kind, arg


def _source_class(kind: str) -> type:
    module_name, class_name = SOURCES[kind]
    return getattr(importlib.import_module(module_name), class_name)


def check_source(spec: str, needs_lanes: bool = False, label: str = "data") -> str:
    """``spec`` if it names a source well (see the module docstring), without opening it.

    Args:
        spec: The source spec.
        needs_lanes: A map model reads it: refuse a source whose scenes have no lanes.
        label: The option that gave the spec (named in errors).

    Raises:
        ValueError: naming ``label`` and the spec: an unknown kind, a missing argument,
            an unknown parameter (listing the valid ones), or no lanes for a map model.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"{label}: empty data source spec")
    ranged = split_range(spec)
    if ranged is not None:
        check_source(ranged[0], needs_lanes, label)
        return spec
    if "[" in spec and spec.rstrip().endswith("]"):
        raise ValueError(f"{label} {spec!r}: a scene range is [START:STOP] with integers")
    kind, arg = _kind_and_arg(spec)
    if needs_lanes and LANES[kind] is False:
        raise ValueError(
            f"{label} {spec!r}: {kind} scenes have no lane nodes, which a map model reads; "
            "train a mapless model on it (--input mapless) or give a source with a map"
        )
    if kind != "synthetic":
        if not arg:
            raise ValueError(f"{label}: data source {kind!r} needs an argument: {kind}:...")
        return spec
    params = parse_params(arg)
    valid = [n for n in inspect.signature(_source_class(kind)).parameters if n != "self"]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(
            f"{label} {spec!r}: unknown parameter {', '.join(unknown)}; "
            f"{kind} takes {', '.join(valid)}"
        )
    return spec


def open_source(spec: str, lane_edges: bool = True) -> SceneSource:
    """Open the scene source a spec names (see the module docstring).

    Args:
        spec: The source spec.
        lane_edges: Derive the lane -> lane relations where that is costly: False opens
            Argoverse 1 mini without its geometric rebuild of the lane graph (only the
            successor / predecessor edges within each lane), for the backbones that do
            not read it (:func:`fokd_pyg.nn.registry.reads_lane_edges`). The other
            sources read their lane graph from the data at no extra cost and keep it.
    """
    check_source(spec, label="source")
    ranged = split_range(spec)
    if ranged is not None:
        inner, start, stop = ranged
        return SceneRange(open_source(inner, lane_edges), start, stop)
    kind, arg = _kind_and_arg(spec)
    cls = _source_class(kind)
    if kind == "synthetic":
        return cls(**parse_params(arg))
    if "lane_topology" in inspect.signature(cls).parameters:
        return cls(arg, lane_topology=lane_edges)
    return cls(arg)
