"""Tests for fokd_pyg/data/synthetic/roads.py: junctions with 3 and 4 arms at irregular
angles, and curved roads."""

from __future__ import annotations

import numpy as np

from fokd_pyg.data.synthetic import SyntheticTown


def test_junctions_have_3_and_4_arms_at_irregular_angles(town: SyntheticTown) -> None:
    counts, off_grid, curved = [], [], 0
    for t in range(town.towns):
        net = town.town(t).net
        counts += net.arm_counts()
        for j in net.junctions:
            for r in j.roads:
                line = net.roads[r].centreline
                end = (
                    line[0]
                    if np.linalg.norm(line[0] - j.position) < np.linalg.norm(line[-1] - j.position)
                    else line[-1]
                )
                ang = np.degrees(np.arctan2(*(end - j.position)[::-1])) % 90.0
                off_grid.append(min(ang, 90.0 - ang))
        for road in net.roads:
            h = np.unwrap(np.arctan2(*np.diff(road.centreline, axis=0).T[::-1]))
            curved += np.degrees(np.abs(h[-1] - h[0])) > 20.0
    assert set(counts) == {3, 4}
    assert np.mean(off_grid) > 5.0, "arms are not all on a square grid"
    assert curved > 0
