"""Source specs on the command line: ``KIND[:ARG]`` -> a :class:`SceneSource`.

==================  ==========================================================
spec                source
==================  ==========================================================
``synthetic``       the procedural town; ``synthetic:scenes=200,seed=1,timing=av2``
``av1-mini:SPLIT``  Argoverse 1 mini, ``train``/``val`` or a path to its ``.npz``
``av1-csv:DIR``     raw Argoverse 1 forecasting CSVs (tracks only)
``av2:DIR``         Argoverse 2 scenario folders (parquet + map json)
``scenes:DIR``      a folder written by ``fokd data synth`` (a bare folder works too)
==================  ==========================================================
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from fokd_pyg.data.source import SceneSource

__all__ = ["SOURCES", "open_source", "parse_params"]

#: spec kind -> (module, class); imported lazily so optional extras stay optional.
SOURCES: dict[str, tuple[str, str]] = {
    "synthetic": ("fokd_pyg.data.synthetic", "SyntheticTown"),
    "av1-mini": ("fokd_pyg.data.argoverse1", "Argoverse1Mini"),
    "av1-csv": ("fokd_pyg.data.argoverse1_csv", "Argoverse1CSV"),
    "av2": ("fokd_pyg.data.argoverse2", "Argoverse2"),
    "scenes": ("fokd_pyg.data.scene_files", "SceneFiles"),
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


def open_source(spec: str) -> SceneSource:
    """Open the scene source a spec names (see the module docstring)."""
    kind, _, arg = spec.partition(":")
    if kind not in SOURCES:
        if Path(spec).is_dir():
            kind, arg = "scenes", spec
        else:
            raise ValueError(f"unknown data source {spec!r}; kinds: {', '.join(SOURCES)}")
    module_name, class_name = SOURCES[kind]
    cls = getattr(importlib.import_module(module_name), class_name)
    if kind == "synthetic":
        return cls(**parse_params(arg))
    if not arg:
        raise ValueError(f"data source {kind!r} needs an argument: {kind}:...")
    return cls(arg)
