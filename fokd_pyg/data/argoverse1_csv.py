"""Raw Argoverse 1 forecasting CSVs: tracks only, exactly a mapless student's input.

One ``<seq_id>.csv`` per sequence, header ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``
(columns may come in any order; extra columns are ignored), one row per track and
timestamp, 50 timestamps at 10 Hz (2 s observed + 3 s future). Parsed with the
:mod:`csv` module; pandas is not needed.

* Steps: the distinct timestamps, sorted, are steps ``0..49``. A file with another number
  of distinct timestamps, or whose consecutive timestamps are not ``dt`` (0.1 s) apart
  within ``tolerance`` (0.02 s), is rejected: a gap would shift every later step.
* Agents: ``AGENT`` (exactly one track) is the focal agent and comes first (index 0);
  ``AV`` (at most one) comes second and is ``Scene.av``; ``OTHERS`` follow in order of
  first appearance. Every agent is :attr:`AgentType.VEHICLE`, since Argoverse 1 has no
  finer type (the same choice as :mod:`fokd_pyg.data.argoverse1`).
* Positions are the city-frame X, Y as float64; no lanes (``Scene.has_map`` is False).
* ``scene_id`` is ``f"av1-csv-{seq_id}"``; ``source`` is the CSV path.

Malformed files (missing column, non-numeric value, wrong number of steps, not 10 Hz,
no ``AGENT`` row, a track listed twice at one timestamp, ...) raise a
:class:`~fokd_pyg.scene.SceneError` that names the field (column), the scene and the file.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import numpy as np

from fokd_pyg.files import files_fingerprint
from fokd_pyg.scene import AgentType, Scene, SceneError

__all__ = ["Argoverse1CSV", "COLUMNS", "parse_argoverse1_csv"]

#: The columns of a raw Argoverse 1 forecasting CSV.
COLUMNS: tuple[str, ...] = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")

_ROLES = ("AGENT", "AV", "OTHERS")


def parse_argoverse1_csv(
    path: str | os.PathLike[str],
    scene_id: str | None = None,
    num_steps: int = 50,
    historical_steps: int = 20,
    dt: float = 0.1,
    tolerance: float = 0.02,
) -> Scene:
    """Read one raw Argoverse 1 forecasting CSV into a validated :class:`Scene`.

    Args:
        path: the ``<seq_id>.csv`` file.
        scene_id: name of the scene; default ``f"av1-csv-{seq_id}"``.
        num_steps: number of distinct timestamps the file must have.
        historical_steps: observed steps (the rest are future).
        dt: expected seconds between consecutive timestamps.
        tolerance: largest accepted deviation from ``dt`` [s].

    Returns:
        A scene with ``positions [N, num_steps, 2]`` float64, ``valid [N, num_steps]``,
        ``focal = 0`` and ``av = 1`` (or None when the file has no AV track).

    Raises:
        SceneError: naming the field, the scene and the file.
    """
    path = Path(path)
    sid = scene_id if scene_id is not None else f"av1-csv-{path.stem}"

    def error(field_name: str, message: str) -> SceneError:
        return SceneError(sid, field_name, message, str(path))

    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise error("<file>", f"unreadable CSV ({type(exc).__name__}: {exc})") from exc
    if not rows:
        raise error("<header>", "empty file: no header row")
    header = [name.strip() for name in rows[0]]
    missing = [name for name in COLUMNS if name not in header]
    if missing:
        raise error(missing[0], f"missing column (header is {','.join(header)})")
    col = {name: header.index(name) for name in COLUMNS}
    body = [(line, row) for line, row in enumerate(rows[1:], start=2) if row]
    if not body:
        raise error("positions", "empty scene: no track rows")

    times = np.empty(len(body), np.float64)
    xy = np.empty((len(body), 2), np.float64)
    track_of_row: list[str] = []
    role: dict[str, str] = {}
    cities: set[str] = set()
    for i, (line, row) in enumerate(body):
        if len(row) != len(header):
            raise error("<row>", f"line {line}: {len(row)} fields, header has {len(header)}")
        for name, target in (("TIMESTAMP", times[i : i + 1]), ("X", xy[i, 0:1]), ("Y", xy[i, 1:2])):
            text = row[col[name]]
            try:
                target[0] = float(text)
            except ValueError:
                raise error(name, f"line {line}: not a number: {text!r}") from None
        track, kind = row[col["TRACK_ID"]].strip(), row[col["OBJECT_TYPE"]].strip()
        if kind not in _ROLES:
            raise error("OBJECT_TYPE", f"line {line}: {kind!r} is none of {', '.join(_ROLES)}")
        if role.setdefault(track, kind) != kind:
            raise error(
                "OBJECT_TYPE", f"line {line}: track {track} is both {role[track]} and {kind}"
            )
        track_of_row.append(track)
        cities.add(row[col["CITY_NAME"]].strip())

    if not np.isfinite(times).all():
        raise error("TIMESTAMP", f"line {body[int(np.argmin(np.isfinite(times)))][0]}: not finite")
    stamps, step = np.unique(times, return_inverse=True)
    if stamps.size != num_steps:
        raise error("TIMESTAMP", f"{stamps.size} distinct timestamps, expected {num_steps}")
    gaps = np.diff(stamps)
    off = np.flatnonzero(np.abs(gaps - dt) > tolerance)
    if off.size:
        k = int(off[0])
        raise error(
            "TIMESTAMP",
            f"not {1 / dt:g} Hz: steps {k} -> {k + 1} are {gaps[k]:.4f} s apart "
            f"(expected {dt} +- {tolerance} s)",
        )
    if len(cities) > 1:
        raise error("CITY_NAME", f"several cities in one sequence: {sorted(cities)}")

    by_role = {kind: [t for t, r in role.items() if r == kind] for kind in _ROLES}
    if len(by_role["AGENT"]) != 1:
        raise error("OBJECT_TYPE", f"expected one AGENT track, found {len(by_role['AGENT'])}")
    if len(by_role["AV"]) > 1:
        raise error("OBJECT_TYPE", f"expected at most one AV track, found {len(by_role['AV'])}")
    order = by_role["AGENT"] + by_role["AV"] + by_role["OTHERS"]  # dicts keep first appearance
    index = {track: a for a, track in enumerate(order)}
    agent = np.array([index[t] for t in track_of_row], np.int64)

    n = len(order)
    flat = agent * num_steps + step
    if np.unique(flat).size != flat.size:
        dup = int(np.flatnonzero(np.bincount(flat) > 1)[0])
        raise error(
            "TRACK_ID",
            f"track {order[dup // num_steps]} has two rows at step {dup % num_steps}",
        )
    positions = np.zeros((n, num_steps, 2), np.float64)
    valid = np.zeros((n, num_steps), bool)
    positions[agent, step] = xy
    valid[agent, step] = True
    scene = Scene(
        scene_id=sid,
        positions=positions,
        valid=valid,
        agent_type=np.full(n, AgentType.VEHICLE, np.int64),
        focal=0,
        historical_steps=historical_steps,
        av=1 if by_role["AV"] else None,
        dt=dt,
        city=cities.pop(),
        source=str(path),
    )
    return scene.validate()


def _sort_key(path: Path) -> tuple[int, int, str]:
    stem = path.stem
    return (0, int(stem), stem) if stem.isdigit() else (1, 0, stem)


class Argoverse1CSV:
    """Raw Argoverse 1 forecasting CSVs as a tracks-only :class:`SceneSource`.

    Args:
        root: a folder of ``<seq_id>.csv`` files (sorted by numeric ``seq_id``) or one CSV.
        tolerance: accepted deviation of the step length from 0.1 s [s].
    """

    validates_scenes = True  # scenes come back validated (see SceneSource)

    def __init__(self, root: str | os.PathLike[str], tolerance: float = 0.02) -> None:
        root_path = Path(root)
        if root_path.is_file():
            files = [root_path]
        elif root_path.is_dir():
            files = sorted(root_path.glob("*.csv"), key=_sort_key)
            if not files:
                raise FileNotFoundError(f"no .csv files in {root_path}")
        else:
            raise FileNotFoundError(f"Argoverse 1 CSV path not found: {root_path}")
        self.root = root_path.resolve()
        self.files = [f.resolve() for f in files]
        self.tolerance = tolerance
        self.name = f"av1-csv-{self.root.stem}"

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> Scene:
        return parse_argoverse1_csv(self.files[index], tolerance=self.tolerance)

    def cache_key(self) -> dict[str, Any]:
        return {
            "kind": "av1-csv",
            "path": str(self.root),
            "files": len(self.files),
            "fingerprint": files_fingerprint(self.files),
            "tolerance": self.tolerance,
        }

    def __repr__(self) -> str:
        return f"Argoverse1CSV({str(self.root)!r})"
