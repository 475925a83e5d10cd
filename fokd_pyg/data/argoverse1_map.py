"""The Argoverse 1 HD vector map: one city's lanes, parsed once and cut to scenes.

Argoverse 1 ships its map in ``map_files/``, one set of files per city (``PIT`` = city id
10314, ``MIA`` = 10316); :mod:`~fokd_pyg.data.argoverse1_map_xml` describes the files and
parses the lane graph into a :class:`~fokd_pyg.data.argoverse1_vector_map.VectorMap`
(lanes as arrays, with the spatial index that cuts them to scenes).

:func:`load_vector_map` parses a city's XML once per process (an in-memory cache keyed
by the file's path and content digest) and, with ``cache_dir``, keeps the parsed arrays
in a small ``.npz`` keyed by the XML's (and json's) SHA-1, so that later processes skip
the parse. :func:`parse_vector_map` parses without any cache.

Bad input is described in :mod:`~fokd_pyg.data.argoverse1_map_xml`: unusable lanes are
skipped with a :class:`MapWarning` naming the file and lane ids, a file that is not
well-formed XML raises :class:`MapError`, a missing file :class:`MapNotFoundError`.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np

from fokd_pyg.data.argoverse1_map_xml import parse_vector_map
from fokd_pyg.data.argoverse1_vector_map import (
    CITY_IDS,
    MapError,
    MapNotFoundError,
    MapWarning,
    VectorMap,
    lane_table_file,
    vector_map_file,
)
from fokd_pyg.files import atomic_write, file_digest

__all__ = [
    "CITY_IDS",
    "MapError",
    "MapNotFoundError",
    "MapWarning",
    "VectorMap",
    "lane_table_file",
    "load_vector_map",
    "parse_vector_map",
    "vector_map_file",
]

#: Version of the parsed-map arrays (part of the on-disk cache name); bump on any change.
MAP_CACHE_VERSION = 1

_MAPS: dict[tuple[str, str, str], VectorMap] = {}
_LOCK = threading.Lock()


def load_vector_map(
    map_dir: str | os.PathLike[str],
    city: str,
    cache_dir: str | os.PathLike[str] | None = None,
) -> VectorMap:
    """The vector map of ``city`` in ``map_dir``, parsed once per process.

    Args:
        map_dir: the ``map_files/`` folder.
        city: ``PIT`` or ``MIA``.
        cache_dir: optional folder for the parsed arrays
            (``av1-map-{city}-{digest}-v{version}.npz``, written atomically); a later
            process loads them instead of parsing (and repeats no parse warning).

    Raises:
        MapNotFoundError: naming the city and the expected XML file.
        MapError: an unreadable map.
    """
    xml = vector_map_file(map_dir, city)
    if not xml.is_file():
        raise MapNotFoundError(
            f"no Argoverse 1 vector map for city {city!r}: expected {xml}"
            " (the map_files/ folder of the Argoverse 1 HD maps)"
        )
    table = lane_table_file(map_dir, city)
    table_digest = file_digest(table) if table.is_file() else "-"
    key = (str(xml.resolve()), file_digest(xml), table_digest)
    with _LOCK:
        cached = _MAPS.get(key)
    if cached is not None:
        return cached
    npz = None
    if cache_dir is not None:
        tag = f"{key[1][:16]}{'' if table_digest == '-' else '-' + table_digest[:8]}"
        npz = Path(cache_dir) / f"av1-map-{city}-{tag}-v{MAP_CACHE_VERSION}.npz"
    vm = None
    if npz is not None and npz.is_file():
        try:
            with np.load(npz, allow_pickle=False) as z:
                vm = VectorMap.from_arrays({k: z[k] for k in z.files}, xml)
        except (OSError, ValueError, KeyError, EOFError):
            vm = None  # a damaged cache is rebuilt
    if vm is None:
        vm = parse_vector_map(xml, city, table if table.is_file() else None)
        if npz is not None:
            with atomic_write(npz) as f:
                np.savez(f, **vm.arrays())  # type: ignore[arg-type]
    with _LOCK:
        _MAPS[key] = vm
    return vm
