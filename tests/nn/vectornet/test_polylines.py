"""Tests for fokd_pyg/nn/vectornet/polylines.py: agent tracks and lane chunks as polylines
of vectors, their features and the checks on their codes."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.vectornet import VectorNet
from fokd_pyg.nn.vectornet.polylines import agent_polylines, lane_chunks, lane_polylines
from fokd_pyg.scene import Scene

T_OBS = 5


def test_lane_chunks_are_bounded_and_never_mix_lanes_or_scenes() -> None:
    lane_id = torch.tensor([7] * 25 + [3] * 4 + [7] * 3 + [7] * 5)
    batch = torch.tensor([0] * 32 + [1] * 5)
    got = lane_chunks(lane_id, batch, max_segments=10)
    # lane 7: chunks of 10, 10, 5; lane 3: 4; lane 7 again (a new run): 3; scene 1's lane 7: 5
    sizes = [10, 10, 5, 4, 3, 5]
    expected = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    assert torch.equal(got, expected)
    assert torch.equal(lane_chunks(lane_id, batch, 1), torch.arange(37))
    with pytest.raises(ValueError, match="max_segments"):
        lane_chunks(lane_id, batch, 0)


def test_lane_polylines_of_a_graph_respect_the_chunk_size(
    random_scene: Callable[..., Scene],
) -> None:
    scene = random_scene(1, lane_lengths=(23, 4))
    data = build_graph(scene, prune_lanes=False)
    lanes = lane_polylines(data, max_segments=6)
    counts = torch.bincount(lanes.polyline)
    assert counts.tolist() == [6, 6, 6, 5, 4]
    for p in range(lanes.num_polylines):
        assert data["lane"].lane_id[lanes.polyline == p].unique().numel() == 1
    # vector end = start + segment vector, both in the scene frame
    torch.testing.assert_close(lanes.features[:, 2:4], data["lane"].position + data["lane"].vector)


def test_agent_polyline_vectors_follow_the_track_with_gaps(
    random_scene: Callable[..., Scene],
) -> None:
    scene = random_scene(2)
    data = build_graph(scene)
    lines = agent_polylines(data)
    pos = data["agent"].pos
    rows = lines.polyline == 2  # agent 2 is unobserved at step 1
    feats = lines.features[rows]
    assert feats.shape[0] == T_OBS - 1
    starts, ends = feats[:, 0:2], feats[:, 2:4]
    steps = [0, 2, 3, 4]
    torch.testing.assert_close(ends, pos[2, steps])
    # no previous observation at steps 0 and 2: zero-length vectors
    torch.testing.assert_close(starts[:2], pos[2, [0, 2]])
    torch.testing.assert_close(starts[2:], pos[2, [2, 3]])
    # time feature: 0 at the current step, one-hot type
    assert feats[-1, 4].item() == 0.0 and feats[0, 4].item() == pytest.approx(-4 / T_OBS)
    assert feats[:, 5:].sum(1).eq(1).all()
    assert feats[0, 5 + int(scene.agent_type[2])].item() == 1.0


def test_bad_agent_type_names_the_field_and_scene(
    random_scene: Callable[..., Scene],
    make_model: Callable[..., VectorNet],
) -> None:
    data = build_graph(random_scene(3, name="bad-type"))
    data["agent"].type = data["agent"].type + 10
    with pytest.raises(ValueError, match=r"agent\.type.*bad-type"):
        make_model()(data)


def test_kept_lane_segments_split_where_segments_were_dropped(
    random_scene: Callable[..., Scene],
) -> None:
    graph = build_graph(random_scene(23, lane_lengths=(6, 4)))
    keep = torch.ones(graph["lane"].num_nodes, dtype=torch.bool)
    keep[2] = False  # inside the first lane: its kept segments form two polylines
    keep[6:] = False  # the whole second lane
    lanes = lane_polylines(graph, max_segments=10, keep=keep)
    assert lanes.polyline.tolist() == [0, 0, 1, 1, 1]
    full = lane_polylines(graph, max_segments=10)
    torch.testing.assert_close(lanes.features, full.features[keep])
