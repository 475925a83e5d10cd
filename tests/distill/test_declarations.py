"""Tests for fokd_pyg/distill/declarations.py: reading a model's backbone contract."""

from __future__ import annotations

import pytest
from torch import nn

from fokd_pyg.distill.declarations import declared, distribution, require_taps
from fokd_pyg.nn.registry import build_backbone


def test_declarations_are_read_from_the_model() -> None:
    teacher = build_backbone("track-mlp", "map", embed_dim=16)
    assert distribution(teacher, "teacher") == type(teacher).output_distribution
    assert declared(teacher, "distill_taps", "teacher") == type(teacher).distill_taps
    require_taps(teacher, "teacher", list(type(teacher).distill_taps))


def test_a_missing_declaration_or_tap_names_the_model_and_its_role() -> None:
    with pytest.raises(AttributeError, match=r"the student \(Linear\) declares no distill_taps"):
        declared(nn.Linear(2, 2), "distill_taps", "student")
    teacher = build_backbone("track-mlp", "map", embed_dim=16)
    with pytest.raises(KeyError, match=r"tap 'nowhere' is missing on the teacher \(TrackMLP\)"):
        require_taps(teacher, "teacher", ["nowhere"])
