"""Tests for fokd_pyg/nn/hivt/local_encoder.py: blocked and per-edge agent-map attention."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from torch import Tensor
from torch_geometric.data import Batch

from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.nn.hivt import HiVT
from fokd_pyg.scene import Scene


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_blocked_agent_map_attention_equals_the_per_edge_one(
    input: str, make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    import dataclasses

    from fokd_pyg.nn.hivt.inputs import prepare_inputs

    scenes = [build_graph(make_scene(s, n=5, lanes=30)) for s in (3, 4)]
    batch = Batch.from_data_list([g if input == "map" else mapless(g) for g in scenes])
    model = make_model(input)
    args = (model.map_nodes, model.historical_steps, model.local_radius, model._category_sizes)
    inputs = prepare_inputs(batch, *args)
    assert inputs.map_blocks.valid.sum() == inputs.map_edge_index.shape[1]
    with torch.no_grad():
        blocked = model.network(inputs)
        per_edge = model.network(dataclasses.replace(inputs, map_blocks=None))
    for a, b in zip(blocked, per_edge, strict=True):
        assert torch.allclose(a, b, atol=1e-5)


def test_blocked_agent_map_attention_gradients_and_training_mode(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    import dataclasses

    from fokd_pyg.nn.hivt.inputs import prepare_inputs

    batch = Batch.from_data_list([build_graph(make_scene(s, n=5, lanes=30)) for s in (5, 6)])
    model = make_model(dropout=0.0)
    args = (model.map_nodes, model.historical_steps, model.local_radius, model._category_sizes)
    inputs = prepare_inputs(batch, *args)
    params = [p for p in model.parameters()]

    def grads(inp: object) -> list[Tensor | None]:
        loc, scale, pi = model.network(inp)  # type: ignore[arg-type]
        loss = loc.square().mean() + scale.mean() + pi.square().mean()
        return list(torch.autograd.grad(loss, params, allow_unused=True))

    blocked, per_edge = grads(inputs), grads(dataclasses.replace(inputs, map_blocks=None))
    for (name, _), a, b in zip(model.named_parameters(), blocked, per_edge, strict=True):
        if name.endswith("lin_k.bias"):  # the softmax removes q . b_k: zero up to rounding
            continue
        assert a is not None and b is not None, name
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6), name
    # Training mode with dropout: finite outputs and gradients through the blocked layer.
    train = make_model(dropout=0.5).train()
    out = train.network(inputs)
    out[0].square().mean().backward()
    al = train.local_encoder.al_encoder
    assert all(torch.isfinite(t).all() for t in out)
    assert torch.isfinite(al.lane_embed.aggr_embed[2].weight.grad).all()
    assert al.lin_v.weight.grad.abs().sum() > 0
