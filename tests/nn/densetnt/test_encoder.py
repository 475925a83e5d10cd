"""Tests for fokd_pyg/nn/densetnt/encoder.py: the agent-to-lane fusion, the encoder's
outputs, its mapless variant and its refusal of a batch without lanes."""

from __future__ import annotations

import pytest
import torch
from torch_geometric.data import Batch

from fokd_pyg.graph import SceneGraph, mapless
from fokd_pyg.nn.densetnt.encoder import DenseTNTEncoder
from fokd_pyg.nn.densetnt.vectors import focal_frame


def test_a2l_reads_only_its_scene(graphs: list[SceneGraph]) -> None:
    torch.manual_seed(0)
    enc = DenseTNTEncoder(32, depth=1).eval()
    batch = Batch.from_data_list(graphs)
    lane, lane_batch = torch.randn(6, 32), torch.tensor([0, 0, 0, 1, 1, 1])
    focal = torch.randn(2, 32)
    fused = enc.fuse_lanes(lane, lane_batch, focal)
    other = lane.clone()
    other[3:] += 1.0
    focal2 = focal.clone()
    focal2[1] += 1.0
    assert torch.allclose(enc.fuse_lanes(other, lane_batch, focal2)[:3], fused[:3], atol=1e-6)
    with torch.no_grad():
        out = enc(batch, focal_frame(batch))
    assert out.agent.shape == (batch["agent"].num_nodes, 32)
    assert out.lane.shape == out.lane_states.shape == (out.lanes.num_polylines, 32)
    assert int(out.lanes.lengths().max()) <= 9


def test_the_clean_encoder_scores_lanes_on_their_features_before_a2l(
    graphs: list[SceneGraph],
) -> None:
    torch.manual_seed(0)
    enc = DenseTNTEncoder(32, depth=1).eval()
    batch = Batch.from_data_list(graphs)
    with torch.no_grad():
        out = enc(batch, focal_frame(batch))
        alone = enc.point_level_sub_graph(
            out.lanes.features, out.lanes.polyline, out.lanes.num_polylines
        )
        fused = enc.fuse_lanes(
            out.lane_states, out.lanes.batch, out.agent[batch["agent"].focal_index]
        )
    torch.testing.assert_close(out.lane_states, alone, atol=1e-5, rtol=1e-5)  # clean padding
    torch.testing.assert_close(out.lane, fused)
    assert not torch.allclose(out.lane, out.lane_states, atol=1e-3)
    assert out.agent_batch.tolist() == batch["agent"].batch.tolist()


def test_the_mapless_encoder_has_no_lanes_and_a_second_agent_branch(
    graphs: list[SceneGraph],
) -> None:
    torch.manual_seed(0)
    enc = DenseTNTEncoder(32, depth=1, with_map=False).eval()
    assert enc.laneGCN_A2L is None
    batch = mapless(Batch.from_data_list(graphs))
    with torch.no_grad():
        out = enc(batch, focal_frame(batch))
    assert out.lane is None and out.lane_states is None and out.lanes is None
    assert out.graph.global_feature.shape == (batch["agent"].num_nodes, 32)
    assert (out.graph.map_weight > 0).all()  # the second branch takes part in the softmax


def test_the_teacher_encoder_refuses_a_batch_without_lanes(graphs: list[SceneGraph]) -> None:
    enc = DenseTNTEncoder(32, depth=1)
    data = mapless(graphs[0])
    with pytest.raises(ValueError, match=rf"needs 'lane' nodes.*{graphs[0].scene_id}"):
        enc(data, focal_frame(data))
