"""Tests for fokd_pyg/data/registry.py: source specs."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fokd_pyg.data.registry import open_source, parse_params
from fokd_pyg.data.scene_files import SceneFiles


def test_parse_params_types() -> None:
    assert parse_params("scenes=20,seed=3,timing=av2,noise=0.5,parked=false") == {
        "scenes": 20,
        "seed": 3,
        "timing": "av2",
        "noise": 0.5,
        "parked": False,
    }
    assert parse_params("") == {}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_params("scenes")


def test_open_source_kinds(tmp_path: Path, scene_folder: Callable[..., str]) -> None:
    spec = scene_folder(tmp_path / "s", 2, agents=2)
    assert isinstance(open_source(spec), SceneFiles)
    assert isinstance(open_source(str(tmp_path / "s")), SceneFiles)  # a bare folder
    town = open_source("synthetic:scenes=3,seed=1")
    assert len(town) == 3
    with pytest.raises(ValueError, match="needs an argument"):
        open_source("av2")
    with pytest.raises(ValueError, match="unknown data source"):
        open_source("kitti:foo")


def test_check_source_reads_nothing_and_names_what_is_wrong(tmp_path: Path) -> None:
    from fokd_pyg.data.registry import LANES, SOURCES, check_source

    assert set(LANES) == set(SOURCES)
    assert check_source("synthetic:scenes=3,seed=1") == "synthetic:scenes=3,seed=1"
    with pytest.raises(ValueError, match="unknown parameter sed; synthetic takes scenes, seed"):
        check_source("synthetic:sed=1")
    # a map model needs lane nodes; a tracks-only source has none
    missing = str(tmp_path / "nowhere")
    assert check_source(f"av1-csv:{missing}") == f"av1-csv:{missing}"  # not opened
    with pytest.raises(ValueError, match="val_data 'av1-csv:.*': av1-csv scenes have no lane"):
        check_source(f"av1-csv:{missing}", needs_lanes=True, label="val_data")
    with pytest.raises(ValueError, match="empty data source spec"):
        check_source("  ")
