"""Tests for fokd_pyg/data/argoverse2_files.py: Argoverse 2's map json read directly
(equal to av2's map API on the shared sensor-log maps) and its lane geometry helpers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.data.argoverse2_files import (
    midpoint_centerline,
    read_map_lanes,
    resample_polyline,
    resample_polylines,
)
from fokd_pyg.scene import SceneError

NEEDS_AV2 = "the av2 package is not installed: pip install 'fokd-pyg[av2]' to run Argoverse 2 tests"


def test_direct_map_reader_equals_av2_on_the_sensor_log_maps(shared_data: Path) -> None:
    """Larger maps (150-211 lane segments, boundaries of 2 to 49 points)."""
    pytest.importorskip("av2", reason=NEEDS_AV2)
    from av2.map.map_api import ArgoverseStaticMap

    from fokd_pyg.data.argoverse2_lanes import av2_lane_records

    files = sorted((shared_data / "argoverse2" / "sensor_logs").glob("*/map/log_map_archive_*"))
    if not files:
        pytest.skip("no Argoverse 2 sensor-log maps in the shared data")
    for path in files:
        direct = read_map_lanes(path, lambda f, m: SceneError("map", f, m))
        reference = av2_lane_records(ArgoverseStaticMap.from_json(path))
        assert [r.map_id for r in direct] == [r.map_id for r in reference]
        for got, want in zip(direct, reference):
            np.testing.assert_array_equal(got.centerline, want.centerline, err_msg=str(path))
            assert (got.successors, got.left, got.right, got.is_intersection) == (
                want.successors,
                want.left,
                want.right,
                want.is_intersection,
            )


def test_batched_resampling_equals_one_at_a_time() -> None:
    rng = np.random.default_rng(0)
    lines = [np.cumsum(rng.normal(size=(n, 3)), axis=0) for n in (2, 3, 7, 19, 50, 19, 9)]
    batched = resample_polylines(lines, 10)
    for line, got in zip(lines, batched):
        np.testing.assert_array_equal(got, resample_polyline(line, 10))
        assert np.allclose(got[[0, -1]], line[[0, -1]])
        steps = np.linalg.norm(np.diff(got, axis=0), axis=1)
        assert steps.sum() <= np.linalg.norm(np.diff(line, axis=0), axis=1).sum() + 1e-9
    straight = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    np.testing.assert_allclose(resample_polyline(straight, 11)[:, 0], np.arange(11.0))
    # a cul-de-sac: one boundary of a single point pairs it with each point of the other
    tip, arc = np.array([[0.0, 0.0, 0.0]]), np.array([[2.0, 0, 0], [0, 2.0, 0], [-2.0, 0, 0]])
    np.testing.assert_array_equal(midpoint_centerline(tip, arc), [[1, 0], [0, 1], [-1, 0]])
