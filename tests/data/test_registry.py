"""Tests for fokd_pyg/data/registry.py: source specs."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fokd_pyg.data.registry import check_source, open_source, parse_params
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


def test_a_spec_may_end_in_a_scene_range() -> None:
    from fokd_pyg.data.registry import split_range
    from fokd_pyg.data.source import SceneRange

    assert split_range("av1-mini:train[:3052]") == ("av1-mini:train", None, 3052)
    assert split_range("synthetic:scenes=10[-3:]") == ("synthetic:scenes=10", -3, None)
    assert split_range("synthetic") is None
    whole = open_source("synthetic:scenes=10,seed=3")
    tail = open_source("synthetic:scenes=10,seed=3[7:]")
    assert isinstance(tail, SceneRange) and len(tail) == 3
    assert tail[0].focal == whole[7].focal
    assert (tail[0].positions == whole[7].positions).all()
    assert check_source("synthetic:scenes=10[2:5]") == "synthetic:scenes=10[2:5]"
    with pytest.raises(ValueError, match="a scene range is \\[START:STOP\\] with integers"):
        check_source("synthetic[a:b]", label="--data")
    with pytest.raises(ValueError, match="unknown parameter sed"):
        check_source("synthetic:sed=1[:4]")  # the spec inside the range is checked too
    with pytest.raises(ValueError, match="are empty"):
        open_source("synthetic:scenes=10[8:2]")


def test_av1_spec_opens_the_raw_csvs_with_their_hd_map() -> None:
    from fokd_pyg.data.argoverse1_raw import Argoverse1

    root = Path(__file__).parent / "fixtures" / "av1"
    assert check_source(f"av1:{root}", needs_lanes=True) == f"av1:{root}"
    source = open_source(f"av1:{root}")
    assert isinstance(source, Argoverse1) and len(source) == 2
    assert source[0].lane_start.shape[0] > 0  # lanes from the map, unlike av1-csv:
    assert len(open_source(f"av1:{root}[1:]")) == 1
