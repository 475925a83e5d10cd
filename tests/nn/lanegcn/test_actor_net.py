"""fokd_pyg/nn/lanegcn/actor_net.py: the contiguous-tail input and the 1D CNN with FPN."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.lanegcn.actor_net import ActorNet, actor_inputs
from fokd_pyg.scene import Scene


def test_actor_inputs_keep_the_tail_that_ends_now() -> None:
    t_obs = 5
    pos = np.zeros((3, t_obs + 1, 2), np.float32)
    pos[:, :, 0] = np.arange(t_obs + 1) * np.array([[1.0], [2.0], [3.0]])
    pos[1, :, 1] = np.arange(t_obs + 1) ** 2  # agent 1 curves
    valid = np.ones((3, t_obs + 1), bool)
    valid[1, 2] = False  # a gap: only steps 3, 4 are the tail
    valid[2, t_obs - 1 :] = False  # gone now
    scene = Scene(
        scene_id="tail",
        positions=pos,
        valid=valid,
        agent_type=np.zeros(3, np.int64),
        focal=0,
        historical_steps=t_obs,
    )
    graph = build_graph(scene, with_lanes=False, with_proxies=False)
    inputs = actor_inputs(graph)
    feats = inputs.features  # [N, 3, T_obs], scene frame = agent 0 along +x
    assert feats.shape == (3, 3, t_obs)
    assert feats[0, 2].tolist() == [1.0] * 5
    assert feats[0, 0].tolist() == [0.0, 1.0, 1.0, 1.0, 1.0]
    assert feats[1, 2].tolist() == [0.0, 0.0, 0.0, 1.0, 1.0]
    assert feats[1, 0].tolist() == [0.0, 0.0, 0.0, 0.0, 2.0]
    assert feats[1, 1].tolist() == [0.0, 0.0, 0.0, 0.0, 7.0]  # 16 - 9
    assert bool((feats[2] == 0).all())
    assert inputs.current.tolist() == [True, True, False]
    assert torch.allclose(inputs.position, graph["agent"].pos[:, t_obs - 1])


@pytest.mark.parametrize("steps", [20, 10, 11, 7])
def test_actor_net_shapes(steps: int) -> None:
    torch.manual_seed(0)
    net = ActorNet(16)
    x = torch.randn(4, 3, steps)
    out = net(x)
    assert out.shape == (4, 16)
    assert torch.allclose(net(x[2:3]), out[2:3], atol=1e-6)  # actors do not mix


def test_actor_net_parameters_and_pyramid() -> None:
    net = ActorNet(128)
    assert sum(p.numel() for p in net.parameters()) == 422_720
    assert [len(s) for s in net.stages] == [2, 2, 2]
    assert [s[0].conv1.stride[0] for s in net.stages] == [1, 2, 2]
    # every pyramid level reaches the output: zeroing the coarsest lateral changes it
    x = torch.randn(2, 3, 20)
    before = net(x)
    with torch.no_grad():
        net.lateral[2].norm.weight.zero_()
        net.lateral[2].norm.bias.zero_()
    assert not torch.allclose(net(x), before)
