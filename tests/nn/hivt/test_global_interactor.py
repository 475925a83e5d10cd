"""Tests for fokd_pyg/nn/hivt/global_interactor.py: agent-agent attention at the current
step (invariant to a rigid motion of the scene, scene by scene, its ``global`` tap)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import torch
from torch_geometric.data import Batch

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.hivt.global_interactor import GlobalInteractor
from fokd_pyg.nn.hivt.inputs import HiVTInputs, prepare_inputs
from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.scene import Scene

T_OBS, D, K = 20, 32, 3


def _interactor() -> GlobalInteractor:
    torch.manual_seed(0)
    return GlobalInteractor(T_OBS, D, 2, num_modes=K, num_heads=4, num_layers=2).eval()


def _inputs(data) -> HiVTInputs:
    return prepare_inputs(data, "lane", T_OBS, 50.0, [2, 3, 2])


def _moved(inputs: HiVTInputs, angle: float, shift: tuple[float, float]) -> HiVTInputs:
    """``inputs`` in a scene frame rotated by ``angle`` and shifted by ``shift``."""
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, s], [-s, c]])  # row vectors: v @ rot rotates by +angle
    heading = inputs.heading + angle
    return dataclasses.replace(
        inputs,
        pos=inputs.pos @ rot + torch.tensor(shift),
        heading=heading,
        cos=torch.cos(heading),
        sin=torch.sin(heading),
    )


def test_output_shape_and_the_global_tap(make_scene: Callable[..., Scene]) -> None:
    inputs = _inputs(build_graph(make_scene(0)))
    interactor = _interactor()
    local = torch.randn(inputs.pos.shape[0], D)
    with torch.no_grad(), TapRecorder(interactor) as taps:
        out = interactor(local, inputs)
    assert out.shape == (K, inputs.pos.shape[0], D)
    assert taps["global"].value.shape == (inputs.pos.shape[0], D)
    assert torch.equal(taps["global"].mask, inputs.current)
    expect = interactor.multihead_proj(taps["global"].value).view(-1, K, D).transpose(0, 1)
    torch.testing.assert_close(out, expect)


def test_a_rigid_motion_of_the_scene_changes_nothing(make_scene: Callable[..., Scene]) -> None:
    inputs = _inputs(build_graph(make_scene(1)))
    interactor = _interactor()
    local = torch.randn(inputs.pos.shape[0], D)
    with torch.no_grad():
        out = interactor(local, inputs)
        moved_inputs = _moved(inputs, 2.3, (40.0, -17.0))
        moved = interactor(local, moved_inputs)
        # positions moved but headings kept: relative poses change, and so does the output
        skewed = interactor(local, dataclasses.replace(inputs, pos=moved_inputs.pos))
    assert inputs.global_edge_index.shape[1] > 0
    torch.testing.assert_close(moved, out, atol=1e-4, rtol=1e-4)
    assert not torch.allclose(skewed, out, atol=1e-3)


def test_agents_interact_only_within_their_scene(make_scene: Callable[..., Scene]) -> None:
    graphs = [build_graph(make_scene(s)) for s in (2, 3)]
    interactor = _interactor()
    n0 = graphs[0]["agent"].num_nodes
    together = _inputs(Batch.from_data_list(graphs))
    local = torch.randn(together.pos.shape[0], D)
    with torch.no_grad():
        both = interactor(local, together)
        alone = interactor(local[:n0], _inputs(graphs[0]))
        changed = local.clone()
        changed[n0:] += 1.0  # only the second scene's agents
        other = interactor(changed, together)
    torch.testing.assert_close(both[:, :n0], alone, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(other[:, :n0], both[:, :n0])
    assert not torch.allclose(other[:, n0:], both[:, n0:])
