"""Tests for fokd_pyg/nn/hivt/official.py: official checkpoints into the library's HiVT."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.hivt import HiVT, load_official_state_dict
from fokd_pyg.nn.hivt.official import local_to_official_key, official_to_local_key
from fokd_pyg.scene import Scene


def test_load_official_state_dict_from_inverse_mapping(
    make_scene: Callable[..., Scene], make_model: Callable[..., HiVT]
) -> None:
    source, target = make_model(seed=1), make_model(seed=2)
    official = {local_to_official_key(k): v.clone() for k, v in source.state_dict().items()}
    official["local_encoder.temporal_encoder.attn_mask"] = torch.zeros(21, 21)  # official buffer
    checkpoint = {"state_dict": {"model." + k: v for k, v in official.items()}, "epoch": 63}
    load_official_state_dict(target, checkpoint)
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value), key
    graph = build_graph(make_scene(0))
    with torch.no_grad():
        assert torch.equal(source(graph)["loc"], target(graph)["loc"])
    assert official_to_local_key("local_encoder.temporal_encoder.attn_mask") is None
    assert official_to_local_key("module.decoder.pi.0.weight") == "decoder.pi.0.weight"


def test_load_official_state_dict_strict_errors(make_model: Callable[..., HiVT]) -> None:
    official = {local_to_official_key(k): v for k, v in make_model().state_dict().items()}
    with pytest.raises(RuntimeError, match="agent_type_embed"):
        load_official_state_dict(make_model("mapless"), official)
    result = load_official_state_dict(make_model("mapless"), official, strict=False)
    assert "local_encoder.al_encoder.age_embed" in result.missing_keys
    official.pop("decoder.pi.6.bias")
    with pytest.raises(RuntimeError, match="decoder.pi.6.bias"):
        load_official_state_dict(make_model(), official)
