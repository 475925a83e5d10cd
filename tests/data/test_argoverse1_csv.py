"""Tests for fokd_pyg.data.argoverse1_csv on CSVs written in the raw Argoverse 1 layout."""

from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.argoverse1_csv import COLUMNS, Argoverse1CSV, parse_argoverse1_csv
from fokd_pyg.data.registry import open_source
from fokd_pyg.scene import AgentType, SceneError

T0 = 315968386.3251816  # a raw Argoverse 1 timestamp [s]
AV_ID = "00000000-0000-0000-0000-000000000000"
AGENT_ID = "00000000-0000-0000-0000-000000000173"
OTHER_ID = "00000000-0000-0000-0000-000000000042"


def _track(
    steps: range | list[int], x0: float, vx: float, y: float
) -> dict[int, tuple[float, float]]:
    return {t: (x0 + vx * t, y) for t in steps}


def _tracks() -> dict[str, tuple[str, dict[int, tuple[float, float]]]]:
    """track id -> (OBJECT_TYPE, {step: (x, y)}): an other car with a gap, the agent, the AV."""
    other_steps = [*range(10, 20), *range(25, 31)]
    return {
        OTHER_ID: ("OTHERS", _track(other_steps, 2990.0, 0.5, 1440.0)),
        AGENT_ID: ("AGENT", _track(range(50), 3000.0, 1.0, 1436.25)),
        AV_ID: ("AV", _track(range(50), 3010.0, 1.2, 1432.5)),
    }


def _write_csv(
    path: Path,
    tracks: dict[str, tuple[str, dict[int, tuple[float, float]]]],
    stamps: np.ndarray | None = None,
    columns: tuple[str, ...] = COLUMNS,
    city: str = "MIA",
) -> Path:
    """Write rows sorted by timestamp, as the raw files are (with millisecond jitter)."""
    if stamps is None:
        stamps = T0 + 0.1 * np.arange(50) + 0.001 * np.sin(np.arange(50))
    rows = []
    for track_id, (kind, steps) in tracks.items():
        for t, (x, y) in steps.items():
            values = {"TIMESTAMP": repr(float(stamps[t])), "TRACK_ID": track_id,
                      "OBJECT_TYPE": kind, "X": str(x), "Y": str(y), "CITY_NAME": city,
                      "EXTRA": "1"}  # fmt: skip
            rows.append((float(stamps[t]), [values[c] for c in columns]))
    rows.sort(key=lambda r: r[0])
    path.write_text("\n".join([",".join(columns)] + [",".join(r) for _, r in rows]) + "\n")
    return path


def test_parse_hand_case(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "3861.csv", _tracks())
    scene = parse_argoverse1_csv(path)
    assert scene.scene_id == "av1-csv-3861" and scene.source == str(path) and scene.city == "MIA"
    assert (scene.num_agents, scene.num_steps, scene.historical_steps) == (3, 50, 20)
    assert scene.focal == 0 and scene.av == 1  # AGENT first, AV second, then OTHERS
    assert not scene.has_map and (scene.agent_type == AgentType.VEHICLE).all()
    np.testing.assert_allclose(scene.positions[0, 19], [3019.0, 1436.25])
    np.testing.assert_allclose(scene.positions[1, 49], [3010.0 + 1.2 * 49, 1432.5])
    assert scene.valid[:2].all()
    expected = np.zeros(50, bool)
    expected[10:20] = expected[25:31] = True
    np.testing.assert_array_equal(scene.valid[2], expected)
    np.testing.assert_allclose(scene.positions[2, 27], [2990.0 + 0.5 * 27, 1440.0])
    assert scene.positions.dtype == np.float64


def test_column_order_and_extra_columns(tmp_path: Path) -> None:
    columns = ("CITY_NAME", "Y", "EXTRA", "X", "OBJECT_TYPE", "TRACK_ID", "TIMESTAMP")
    a = parse_argoverse1_csv(_write_csv(tmp_path / "1.csv", _tracks(), columns=columns))
    b = parse_argoverse1_csv(_write_csv(tmp_path / "2.csv", _tracks()))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.valid, b.valid)


def test_no_av_track(tmp_path: Path) -> None:
    tracks = _tracks()
    del tracks[AV_ID]
    scene = parse_argoverse1_csv(_write_csv(tmp_path / "5.csv", tracks))
    assert scene.av is None and scene.num_agents == 2
    assert scene.valid[1].sum() == 16  # the other car


def test_folder_source_sorted_numerically(tmp_path: Path) -> None:
    for seq in (10, 2, 1):
        _write_csv(tmp_path / f"{seq}.csv", _tracks())
    src = open_source(f"av1-csv:{tmp_path}")
    assert isinstance(src, Argoverse1CSV) and len(src) == 3
    assert [src[i].scene_id for i in range(3)] == ["av1-csv-1", "av1-csv-2", "av1-csv-10"]
    assert len(Argoverse1CSV(tmp_path / "2.csv")) == 1
    (tmp_path / "sub").mkdir()
    with pytest.raises(FileNotFoundError, match="no .csv"):
        Argoverse1CSV(tmp_path / "sub")


def test_cache_key_changes_with_files(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "1.csv", _tracks())
    key = Argoverse1CSV(tmp_path).cache_key()
    json.dumps(key)
    assert key["kind"] == "av1-csv" and key["files"] == 1
    os.utime(path, ns=(5, 5))
    assert Argoverse1CSV(tmp_path).cache_key()["fingerprint"] == key["fingerprint"]
    text = path.read_text()
    path.write_text(text.replace("1.", "2.", 1))  # same size, new bytes, old times
    os.utime(path, ns=(5, 5))
    assert Argoverse1CSV(tmp_path).cache_key()["fingerprint"] != key["fingerprint"]
    _write_csv(tmp_path / "2.csv", _tracks())
    assert Argoverse1CSV(tmp_path).cache_key()["files"] == 2


# --- malformed files --------------------------------------------------------------


def _raises(path: Path, field: str, match: str) -> SceneError:
    with pytest.raises(SceneError, match=match) as info:
        parse_argoverse1_csv(path)
    err = info.value
    assert err.field == field and err.scene_id == f"av1-csv-{path.stem}"
    assert str(path) in str(err) and repr(field) in str(err)
    return err


def test_missing_column(tmp_path: Path) -> None:
    columns = tuple(c for c in COLUMNS if c != "X")
    _raises(_write_csv(tmp_path / "7.csv", _tracks(), columns=columns), "X", "missing column")


def test_non_numeric_x(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "7.csv", _tracks())
    lines = path.read_text().splitlines()
    fields = lines[4].split(",")
    fields[3] = "3.0.1"
    lines[4] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    _raises(path, "X", "line 5: not a number: '3.0.1'")


@pytest.mark.parametrize("num_stamps", [49, 51])
def test_wrong_number_of_steps(tmp_path: Path, num_stamps: int) -> None:
    stamps = T0 + 0.1 * np.arange(51)
    tracks = {
        k: (kind, _track(range(num_stamps), 3000.0, 1.0, 1.0)) for k, (kind, _) in _tracks().items()
    }
    path = _write_csv(tmp_path / "8.csv", tracks, stamps=stamps)
    _raises(path, "TIMESTAMP", f"{num_stamps} distinct timestamps, expected 50")


def test_not_10_hz(tmp_path: Path) -> None:
    stamps = T0 + 0.1 * np.arange(50)
    stamps[30:] += 0.05  # a 0.15 s step between 29 and 30
    _raises(_write_csv(tmp_path / "9.csv", _tracks(), stamps=stamps), "TIMESTAMP", "steps 29 -> 30")


def test_no_agent_row(tmp_path: Path) -> None:
    tracks = _tracks()
    del tracks[AGENT_ID]
    _raises(_write_csv(tmp_path / "11.csv", tracks), "OBJECT_TYPE", "one AGENT track, found 0")


def test_two_agent_tracks_and_unknown_type(tmp_path: Path) -> None:
    tracks = _tracks()
    tracks[OTHER_ID] = ("AGENT", tracks[OTHER_ID][1])
    _raises(_write_csv(tmp_path / "12.csv", tracks), "OBJECT_TYPE", "found 2")
    tracks[OTHER_ID] = ("PEDESTRIAN", tracks[OTHER_ID][1])
    _raises(_write_csv(tmp_path / "13.csv", tracks), "OBJECT_TYPE", "'PEDESTRIAN'")


def test_duplicate_row(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "14.csv", _tracks())
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, lines[-1]]) + "\n")
    _raises(path, "TRACK_ID", "two rows at step 49")


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_non_finite_position(tmp_path: Path, value: str) -> None:
    tracks = _tracks()
    tracks[AV_ID][1][12] = (float(value), 1432.5)
    _raises(_write_csv(tmp_path / "15.csv", tracks), "positions", "agent 1, step 12")


@pytest.mark.parametrize(("value", "shown"), [(1e300, "1e+300"), (3e38, "3e+38")])
def test_a_huge_position_is_refused_with_its_distance_and_no_overflow_warning(
    tmp_path: Path, value: float, shown: str
) -> None:
    tracks = _tracks()
    tracks[OTHER_ID][1][12] = (value, 1440.0)
    path = _write_csv(tmp_path / "19.csv", tracks)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's overflow RuntimeWarning included
        err = _raises(path, "positions", re.escape(f"agent 2 at step 12 lies {shown} m from the"))
    assert "the bound is 10000 m" in str(err)


def test_empty_scene(tmp_path: Path) -> None:
    path = tmp_path / "16.csv"
    path.write_text(",".join(COLUMNS) + "\n")
    _raises(path, "positions", "empty scene")
    path.write_text("")
    _raises(path, "<header>", "empty file")


def test_focal_unobserved_at_current_step(tmp_path: Path) -> None:
    tracks = _tracks()
    del tracks[AGENT_ID][1][19]
    _raises(_write_csv(tmp_path / "17.csv", tracks), "focal", "current step 19")


def test_short_row(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "18.csv", _tracks())
    lines = path.read_text().splitlines()
    lines[3] = lines[3].rsplit(",", 1)[0]
    path.write_text("\n".join(lines) + "\n")
    _raises(path, "<row>", "line 4: 5 fields")
