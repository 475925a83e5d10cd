"""The protocol every scene source implements, and where named real datasets live."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from fokd_pyg.scene import Scene

__all__ = ["FirstScenes", "SceneRange", "SceneSource", "data_root", "validates_scenes"]


@runtime_checkable
class SceneSource(Protocol):
    """An indexable, deterministic collection of :class:`~fokd_pyg.scene.Scene` s.

    ``cache_key()`` returns a JSON-serialisable description (source kind, parameters,
    input-file fingerprints) that changes whenever the scenes could change; the cached
    dataset hashes it together with the graph parameters and a schema version.

    A source whose ``__getitem__`` returns scenes already checked by
    :meth:`~fokd_pyg.scene.Scene.validate` may say so with a ``validates_scenes = True``
    attribute (every built-in source does): the dataset builder then skips checking them
    a second time. Without it every scene is validated before its graph is built.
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


def validates_scenes(source: SceneSource) -> bool:
    """Whether ``source`` returns validated scenes (its ``validates_scenes`` attribute;
    False when it has none)."""
    return bool(getattr(source, "validates_scenes", False))


class FirstScenes:
    """The first ``count`` scenes of ``source`` (all of them when it has fewer), as a
    source of their own: a dataset built from it reads and caches only those scenes.

    Args:
        source: Any :class:`SceneSource`.
        count: How many scenes, >= 1.
    """

    def __init__(self, source: SceneSource, count: int) -> None:
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        self.source, self.count = source, min(int(count), len(source))
        self.name = f"{source.name}-first{self.count}"

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, index: int) -> Scene:
        if not -self.count <= index < self.count:
            raise IndexError(f"scene {index} out of range for {self.count} scenes")
        return self.source[index % self.count]

    @property
    def validates_scenes(self) -> bool:
        return validates_scenes(self.source)

    def cache_key(self) -> dict[str, Any]:
        return {**self.source.cache_key(), "first": self.count}

    def __repr__(self) -> str:
        return f"FirstScenes({self.source!r}, {self.count})"


class SceneRange:
    """Scenes ``start .. stop - 1`` of ``source`` (Python slice bounds: negative counts
    from the end, out-of-range bounds are clipped), as a source of their own, e.g. a
    tuning split carved out of the training scenes: ``av1-mini:train[:3052]`` to train
    and ``av1-mini:train[3052:]`` to choose settings on.

    Args:
        source: Any :class:`SceneSource`.
        start: First scene (None: 0).
        stop: One past the last scene (None: the end).

    Raises:
        ValueError: when the range holds no scene.
    """

    def __init__(self, source: SceneSource, start: int | None, stop: int | None) -> None:
        self.source = source
        self.start, self.stop, _ = slice(start, stop).indices(len(source))
        if self.stop <= self.start:
            raise ValueError(
                f"scenes [{'' if start is None else start}:{'' if stop is None else stop}] "
                f"of {source.name} ({len(source)} scenes) are empty"
            )
        self.name = f"{source.name}-{self.start}to{self.stop}"

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, index: int) -> Scene:
        count = len(self)
        if not -count <= index < count:
            raise IndexError(f"scene {index} out of range for {count} scenes")
        return self.source[self.start + index % count]

    @property
    def validates_scenes(self) -> bool:
        return validates_scenes(self.source)

    def cache_key(self) -> dict[str, Any]:
        return {**self.source.cache_key(), "range": [self.start, self.stop]}

    def __repr__(self) -> str:
        return f"SceneRange({self.source!r}, {self.start}, {self.stop})"
