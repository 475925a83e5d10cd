"""The protocol every scene source implements, and where named real datasets live."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from fokd_pyg.scene import Scene

__all__ = ["SceneSource", "data_root"]


@runtime_checkable
class SceneSource(Protocol):
    """An indexable, deterministic collection of :class:`~fokd_pyg.scene.Scene` s.

    ``cache_key()`` returns a JSON-serialisable description (source kind, parameters,
    input-file fingerprints) that changes whenever the scenes could change; the cached
    dataset hashes it together with the graph parameters and a schema version.
    """

    name: str

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Scene: ...

    def cache_key(self) -> dict[str, Any]: ...


def data_root() -> Path | None:
    """The folder of named real datasets (``argoverse1_mini/``, ...): ``$FOKD_DATA``, or
    None when it is unset or not a folder. The library never searches for data on its
    own; a source given as a path reads that path."""
    env = os.environ.get("FOKD_DATA")
    if env and Path(env).is_dir():
        return Path(env)
    return None
