"""The protocol every scene source implements, and where the shared data lives."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from fokd_pyg.scene import Scene

__all__ = ["SceneSource", "shared_data_dir"]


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


def shared_data_dir() -> Path | None:
    """The real-data folder: ``$FOKD_DATA`` if set, else the first ``shared/data`` found
    beside the current directory or the package checkout; None when absent."""
    env = os.environ.get("FOKD_DATA")
    if env:
        return Path(env) if Path(env).is_dir() else None
    here = Path(__file__).resolve()
    for base in (Path.cwd(), *Path.cwd().parents, *here.parents):
        candidate = base / "shared" / "data"
        if candidate.is_dir():
            return candidate
    return None
