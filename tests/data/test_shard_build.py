"""Tests for fokd_pyg/data/shard_build.py: a shard built at once equals, field by field
and bit by bit, the shard encoded from graphs built one by one."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from fokd_pyg.data.registry import open_source
from fokd_pyg.data.shard_build import build_encoded_shard
from fokd_pyg.data.shard_codec import decode_shard, encode_shard
from fokd_pyg.graph import SceneGraph, build_graph
from fokd_pyg.scene import Scene, SceneError


def _assert_same_shard(got: dict[str, Any], want: dict[str, Any]) -> None:
    assert {k: v for k, v in got.items() if k != "fields"} == {
        k: v for k, v in want.items() if k != "fields"
    }
    assert [(e["store"], e["attr"]) for e in got["fields"]] == [
        (e["store"], e["attr"]) for e in want["fields"]
    ]
    for g, w in zip(got["fields"], want["fields"], strict=True):
        assert g.keys() == w.keys(), (w["store"], w["attr"])
        for key, value in w.items():
            pairs = zip(g[key], value, strict=True) if key == "tensors" else [(g[key], value)]
            for a, b in pairs:
                if isinstance(b, torch.Tensor):
                    assert a.dtype == b.dtype, (w["store"], w["attr"], key)
                    assert torch.equal(a, b), (w["store"], w["attr"], key)
                else:
                    assert a == b, (w["store"], w["attr"], key)


def _one_by_one(scenes: list[Scene], **kwargs: Any) -> dict[str, Any]:
    return encode_shard([build_graph(s, **kwargs) for s in scenes])


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"proxy_stride": 3, "radius": 7.5},
        {"prune_lanes": False},
        {"with_lanes": False},
        {"with_proxies": False},
        {"lane_dilations": 4},
        {"lane_dilations": 3, "prune_lanes": False},
    ],
)
def test_random_scenes_build_as_one_by_one(
    random_scene: Callable[..., Scene], kwargs: dict[str, Any]
) -> None:
    # Seeds give scenes with and without an AV, lanes and lane edges.
    scenes = [random_scene(seed) for seed in range(12)]
    _assert_same_shard(build_encoded_shard(scenes, **kwargs), _one_by_one(scenes, **kwargs))


def test_agents_without_history_scored_flags_and_far_lanes(
    random_scene: Callable[..., Scene],
) -> None:
    scenes = [random_scene(seed) for seed in range(4)]
    scenes[1].valid[1, :4] = False  # observed only in the future: dropped
    scenes[2].scored = np.arange(len(scenes[2].positions)) % 2 == 1
    scenes[3].lane_start = scenes[3].lane_start + 40.0  # beyond the radius of 30 m
    for s in scenes:
        s.validate()
    kwargs = {"radius": 30.0}
    got = build_encoded_shard(scenes, **kwargs)
    _assert_same_shard(got, _one_by_one(scenes, **kwargs))
    decoded = decode_shard(got)
    assert decoded[1]["agent"].num_nodes == len(scenes[1].positions) - 1
    assert decoded[3]["lane"].num_nodes == 0


def test_real_scenes_with_lane_graphs_build_as_one_by_one(shared_data: Path) -> None:
    if not (shared_data / "argoverse1_mini" / "val.npz").is_file():
        pytest.skip("argoverse1_mini/val.npz not found: this test reads real scenes")
    source = open_source("av1-mini:val", lane_edges=True)
    scenes = [source[i] for i in range(40)]
    assert sum(s.lane_edges["left"].shape[1] for s in scenes) > 0
    _assert_same_shard(build_encoded_shard(scenes), _one_by_one(scenes))
    kwargs = {"lane_dilations": 6}
    _assert_same_shard(build_encoded_shard(scenes, **kwargs), _one_by_one(scenes, **kwargs))


def test_synthetic_scenes_build_as_one_by_one() -> None:
    source = open_source("synthetic:scenes=6")
    scenes = [source[i] for i in range(len(source))]
    _assert_same_shard(build_encoded_shard(scenes), _one_by_one(scenes))


def test_scenes_of_different_lengths_and_no_scenes_fall_back(
    random_scene: Callable[..., Scene],
) -> None:
    scenes = [random_scene(0), random_scene(1, t_obs=6, t_fut=5)]
    _assert_same_shard(build_encoded_shard(scenes), _one_by_one(scenes))
    assert build_encoded_shard([])["count"] == 0
    assert isinstance(decode_shard(build_encoded_shard(scenes))[0], SceneGraph)


def test_bad_arguments_and_invalid_scenes_are_refused(random_scene: Callable[..., Scene]) -> None:
    scenes = [random_scene(0), random_scene(1)]
    with pytest.raises(ValueError, match="radius must be positive"):
        build_encoded_shard(scenes, radius=0.0)
    with pytest.raises(ValueError, match="proxy_stride must be >= 1"):
        build_encoded_shard(scenes, proxy_stride=0)
    scenes[1].positions[0, 0, 0] = np.nan
    with pytest.raises(SceneError, match="rand-1"):
        build_encoded_shard(scenes)
    build_encoded_shard(scenes, validate=False)  # the caller's choice, as build_graph
