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
