"""Scenes on disk: one ``.npz`` per scene (no pickles), written atomically.

``fokd data synth`` writes such a folder; :class:`SceneFiles` reads it back as a source.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.files import atomic_write, files_fingerprint
from fokd_pyg.scene import LANE_EDGE_TYPES, Scene, SceneError

__all__ = ["SceneFiles", "load_scene", "save_scene", "write_scenes"]

_ARRAYS = (
    "positions",
    "valid",
    "agent_type",
    "lane_start",
    "lane_vector",
    "lane_id",
    "is_intersection",
    "turn_direction",
    "traffic_control",
)


def save_scene(path: str | os.PathLike[str], scene: Scene) -> Path:
    """Write ``scene`` to ``path`` (``.npz``) via a temporary file and a rename."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {name: getattr(scene, name) for name in _ARRAYS}
    for rel, edges in scene.lane_edges.items():
        arrays[f"lane_edges_{rel}"] = edges
    if scene.scored is not None:
        arrays["scored"] = scene.scored
    arrays["meta_int"] = np.array(
        [scene.focal, -1 if scene.av is None else scene.av, scene.historical_steps], np.int64
    )
    arrays["meta_dt"] = np.array(scene.dt, np.float64)
    arrays["meta_str"] = np.array([str(scene.scene_id), scene.city])
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)  # type: ignore[arg-type]
    return path


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Read a scene written by :func:`save_scene`; errors name the file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise SceneError(path.stem, "<file>", f"unreadable scene file: {exc}", str(path)) from exc
    missing = [k for k in (*_ARRAYS, "meta_int", "meta_dt", "meta_str") if k not in d]
    if missing:
        raise SceneError(path.stem, missing[0], "missing from the scene file", str(path))
    focal, av, historical_steps = (int(v) for v in d["meta_int"])
    edges = {rel: d[f"lane_edges_{rel}"] for rel in LANE_EDGE_TYPES if f"lane_edges_{rel}" in d}
    return Scene(
        scene_id=str(d["meta_str"][0]),
        focal=focal,
        av=None if av < 0 else av,
        historical_steps=historical_steps,
        dt=float(d["meta_dt"]),
        city=str(d["meta_str"][1]),
        lane_edges=edges,
        scored=d["scored"] if "scored" in d else None,
        source=str(path),
        **{name: d[name] for name in _ARRAYS},
    )


class SceneFiles:
    """A folder of ``*.npz`` scene files, sorted by name, as a scene source."""

    validates_scenes = True  # scenes come back validated (see SceneSource)

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"scene folder {self.root} does not exist")
        self.files = sorted(self.root.glob("*.npz"))
        if not self.files:
            raise FileNotFoundError(f"no *.npz scene files in {self.root}")
        self.name = f"scenes:{self.root}"

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> Scene:
        return load_scene(self.files[index]).validate()

    def cache_key(self) -> dict[str, Any]:
        fingerprint = files_fingerprint(self.files)
        return {"source": "scenes", "root": str(self.root.resolve()), "files": fingerprint}


def write_scenes(source: Any, out: str | os.PathLike[str], progress: bool = True) -> list[Path]:
    """Write every scene of ``source`` to ``out/<index>.npz`` (atomic per file), with a
    progress bar; returns the paths."""
    from tqdm.auto import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    bar = tqdm(
        range(len(source)), desc="writing scenes", disable=not progress, unit="scene", leave=False
    )
    for i in bar:
        paths.append(save_scene(out / f"{i:06d}.npz", source[i]))
    return paths
