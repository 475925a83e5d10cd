"""Argoverse 1 mini: real Argoverse 1.1 scenes with local lane graphs, from one ``.npz``.

The file layout is documented in ``../shared/data/argoverse1_mini/FORMAT.md``: flat
arrays over all scenes of a split, cut into scenes by ``agent_ptr`` / ``lane_ptr``.
:class:`Argoverse1Mini` loads a file once (lazily, on the first scene asked for; with
``allow_pickle=False``) and slices scene ``i`` into a :class:`~fokd_pyg.scene.Scene`.

What a scene holds, and the choices made where the source is silent:

* agents: ``positions [N, 50, 2]`` float32 in the file's frame (city XY minus the scene's
  ``origin``, not rotated), ``valid [N, 50]``; ``historical_steps = 20``, ``dt = 0.1``.
* ``focal = 0``: agent 0 of every scene is the Argoverse "AGENT" track.
* ``av = None``: the file has no AV flag (agent 1 is often, but not always, the AV), so
  the scene frame centres on the focal agent instead of guessing.
* ``agent_type``: every agent is :attr:`AgentType.VEHICLE`. The file has no object types;
  Argoverse 1 forecasting tracks are overwhelmingly vehicles and the raw CSVs
  (:mod:`fokd_pyg.data.argoverse1_csv`) carry no finer type either, so both Argoverse 1
  sources agree and a model trained on one reads the other.
* lanes: ``lane_start``, ``lane_vec`` -> ``lane_vector``, ``lane_id``,
  ``lane_intersection`` -> ``is_intersection``, ``lane_turn`` -> ``turn_direction``,
  ``lane_control`` -> ``traffic_control``.
* ``lane_edges``: the file has no lane connectivity. With ``lane_topology=True``
  (default) all four relations are rebuilt from the geometry by
  :func:`fokd_pyg.data.lane_topology.rebuild_lane_edges`: ``successor`` / ``predecessor``
  within lanes and between lanes whose ends meet (within 1 cm), ``left`` / ``right``
  between lanes that run beside each other (see that module for the rule). With
  ``lane_topology=False`` and ``within_lane_edges=True`` only the relations that are
  certain are derived: ``successor`` from each segment to the next segment of the same
  lane, and ``predecessor`` the reverse; with both False there are none.
* ``scene_id`` is ``f"av1-{split}-{seq_id}"`` (``split`` is ``train``/``val``, or the file's
  stem for another path); ``source`` is the ``.npz`` path; ``city`` is ``PIT``/``MIA``.

Every scene is checked with :meth:`Scene.validate`, so NaN / infinite positions, an empty
scene, a focal agent unobserved at step 19 or a zero lane vector raise a
:class:`~fokd_pyg.scene.SceneError` naming the field, the scene and the file. A file
that cannot be read (truncated, corrupt, missing arrays, inconsistent pointers) raises a
``SceneError`` for scene ``f"av1-{split}"`` naming the file.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.data.lane_topology import TOPOLOGY_VERSION, rebuild_lane_edges
from fokd_pyg.data.source import data_root
from fokd_pyg.files import file_digest
from fokd_pyg.scene import AgentType, Scene, SceneError

__all__ = ["Argoverse1Mini", "NUM_OBS", "NUM_STEPS", "within_lane_edges"]

#: Observed / total steps of an Argoverse 1 scene (2 s + 3 s at 10 Hz).
NUM_OBS = 20
NUM_STEPS = 50

_SPLITS = ("train", "val")

#: array name -> (dtype kind, shape after the leading count; None = any)
_FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "scene_id": ("i", ()),
    "city": ("U", ()),
    "origin": ("f", (2,)),
    "agent_ptr": ("i", ()),
    "agent_xy": ("f", (NUM_STEPS, 2)),
    "agent_valid": ("b", (NUM_STEPS,)),
    "lane_ptr": ("i", ()),
    "lane_start": ("f", (2,)),
    "lane_vec": ("f", (2,)),
    "lane_id": ("i", ()),
    "lane_turn": ("i", ()),
    "lane_control": ("b", ()),
    "lane_intersection": ("b", ()),
}


def within_lane_edges(lane_id: np.ndarray) -> dict[str, np.ndarray]:
    """Successor / predecessor edges between consecutive segments of the same lane.

    Args:
        lane_id: ``[L]`` lane of each segment; a lane's segments are contiguous and in
            driving order.

    Returns:
        ``{"successor": [2, E], "predecessor": [2, E]}`` int64 (source, target) segment
        indices; segment ``i`` -> ``i + 1`` wherever both belong to the same lane.
    """
    lane_id = np.asarray(lane_id)
    src = np.flatnonzero(lane_id[1:] == lane_id[:-1]).astype(np.int64)
    succ = np.stack([src, src + 1])
    return {"successor": succ, "predecessor": succ[::-1].copy()}


class Argoverse1Mini:
    """Scenes of one Argoverse 1 mini ``.npz`` file (see the module docstring).

    Args:
        split_or_path: ``"train"`` or ``"val"`` (resolved under
            ``$FOKD_DATA/argoverse1_mini/``), or a path to such an ``.npz``.
        within_lane_edges: derive successor / predecessor edges between consecutive
            segments of a lane (used when ``lane_topology`` is False).
        lane_topology: rebuild successor / predecessor / left / right edges within and
            between lanes from the geometry (the file has no lane connectivity).

    The arrays are loaded on first use and kept in memory (train: about 115 MB); they
    are not pickled with the source, so worker processes reload the file themselves.
    """

    validates_scenes = True  # scenes come back validated (see SceneSource)

    def __init__(
        self, split_or_path: str, within_lane_edges: bool = True, lane_topology: bool = True
    ) -> None:
        if split_or_path in _SPLITS:
            root = data_root()
            if root is None:
                raise FileNotFoundError(
                    f"Argoverse 1 mini split {split_or_path!r}: set FOKD_DATA to the folder "
                    "that holds argoverse1_mini/, or give the path of the .npz "
                    "(av1-mini:PATH/train.npz)"
                )
            path = root / "argoverse1_mini" / f"{split_or_path}.npz"
            self.split = split_or_path
        else:
            path = Path(split_or_path)
            self.split = path.stem
        if not path.is_file():
            raise FileNotFoundError(f"Argoverse 1 mini file not found: {path}")
        self.path = path.resolve()
        self.within_lane_edges = within_lane_edges
        self.lane_topology = lane_topology
        self.name = f"av1-mini-{self.split}"
        self._data: dict[str, np.ndarray] | None = None
        self._len: int | None = None

    # --- loading -------------------------------------------------------------------

    def _file_error(self, field_name: str, message: str) -> SceneError:
        return SceneError(f"av1-{self.split}", field_name, message, str(self.path))

    def _read(self, names: tuple[str, ...]) -> dict[str, np.ndarray]:
        try:
            with np.load(self.path, allow_pickle=False) as z:
                missing = [k for k in names if k not in z.files]
                if missing:
                    raise self._file_error(missing[0], "missing from the Argoverse 1 mini file")
                return {k: z[k] for k in names}
        except SceneError:
            raise
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
            raise self._file_error(
                "<file>", f"unreadable Argoverse 1 mini file ({type(exc).__name__}: {exc})"
            ) from exc

    def _check(self, d: dict[str, np.ndarray]) -> None:
        """File-level consistency: dtypes, shapes and pointers."""
        for name, (kind, tail) in _FIELDS.items():
            arr = d[name]
            if arr.dtype.kind not in ("iu" if kind == "i" else kind):
                raise self._file_error(name, f"unexpected dtype {arr.dtype}")
            if arr.ndim == 0 or arr.shape[1:] != tail:
                dims = "".join(f", {n}" for n in tail)
                raise self._file_error(name, f"expected shape [n{dims}], got {list(arr.shape)}")
        s = d["scene_id"].shape[0]
        for name in ("city", "origin"):
            if d[name].shape[0] != s:
                raise self._file_error(name, f"expected {s} rows (one per scene)")
        agent_fields = ("agent_xy", "agent_valid")
        lane_fields = tuple(k for k in _FIELDS if k.startswith("lane_") and k != "lane_ptr")
        for ptr_name, arrays in (("agent_ptr", agent_fields), ("lane_ptr", lane_fields)):
            ptr = d[ptr_name]
            count = d[arrays[0]].shape[0]
            if ptr.shape != (s + 1,) or ptr[0] != 0 or ptr[-1] != count or (np.diff(ptr) < 0).any():
                raise self._file_error(ptr_name, f"must rise from 0 to {count} in {s + 1} entries")
            for name in arrays[1:]:
                if d[name].shape[0] != count:
                    raise self._file_error(name, f"expected {count} rows like {arrays[0]}")

    def _arrays(self) -> dict[str, np.ndarray]:
        if self._data is None:
            data = self._read(tuple(_FIELDS))
            self._check(data)
            self._data = data
            self._len = int(data["scene_id"].shape[0])
        return self._data

    def load(self) -> Argoverse1Mini:
        """Load (and check) the whole file now instead of on first access; returns self."""
        self._arrays()
        return self

    # --- SceneSource ---------------------------------------------------------------

    def __len__(self) -> int:
        if self._len is None:
            self._len = int(self._read(("scene_id",))["scene_id"].shape[0])
        return self._len

    def __getitem__(self, index: int) -> Scene:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"scene index {index} out of range for {n} scenes in {self.path}")
        s = index % n
        d = self._arrays()
        a0, a1 = int(d["agent_ptr"][s]), int(d["agent_ptr"][s + 1])
        l0, l1 = int(d["lane_ptr"][s]), int(d["lane_ptr"][s + 1])
        lane_id = d["lane_id"][l0:l1].astype(np.int64)
        lane_start, lane_vector = d["lane_start"][l0:l1].copy(), d["lane_vec"][l0:l1].copy()
        if self.lane_topology:
            edges = rebuild_lane_edges(lane_start, lane_vector, lane_id)
        else:
            edges = within_lane_edges(lane_id) if self.within_lane_edges else {}
        scene = Scene(
            scene_id=f"av1-{self.split}-{int(d['scene_id'][s])}",
            positions=d["agent_xy"][a0:a1].copy(),
            valid=d["agent_valid"][a0:a1].copy(),
            agent_type=np.full(a1 - a0, AgentType.VEHICLE, np.int64),
            focal=0,
            historical_steps=NUM_OBS,
            av=None,
            lane_start=lane_start,
            lane_vector=lane_vector,
            lane_id=lane_id,
            is_intersection=d["lane_intersection"][l0:l1].copy(),
            turn_direction=d["lane_turn"][l0:l1].astype(np.int64),
            traffic_control=d["lane_control"][l0:l1].copy(),
            lane_edges=edges,
            dt=0.1,
            city=str(d["city"][s]),
            source=str(self.path),
        )
        return scene.validate()

    def origin(self, index: int) -> np.ndarray:
        """``[2]`` float64 city-frame XY that scene ``index``'s positions are relative to."""
        return self._arrays()["origin"][index].copy()

    def cache_key(self) -> dict[str, Any]:
        return {
            "kind": "av1-mini",
            "path": str(self.path),
            "sha1": file_digest(self.path),
            "within_lane_edges": self.within_lane_edges,
            "lane_topology": TOPOLOGY_VERSION if self.lane_topology else False,
        }

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_data"] = None
        return state

    def __repr__(self) -> str:
        return f"Argoverse1Mini({str(self.path)!r})"
