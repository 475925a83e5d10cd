"""Tests for fokd_pyg/training/config.py: the run configuration's fields, their checks, the
run-defining fields, and check_config's checks beyond one field."""

from __future__ import annotations

from dataclasses import fields

import pytest

from fokd_pyg.training.config import INPUTS, RUN_DEFINING_FIELDS, TrainConfig, check_config
from fokd_pyg.training.errors import UserError


def test_run_defining_fields_are_train_config_fields() -> None:
    names = [f.name for f in fields(TrainConfig)]
    assert set(RUN_DEFINING_FIELDS) <= set(names)
    assert len(set(RUN_DEFINING_FIELDS)) == len(RUN_DEFINING_FIELDS)
    # where a run writes and how it reports are not what it trains
    assert not {"out", "cache_dir", "threads", "progress", "device"} & set(RUN_DEFINING_FIELDS)


def test_every_field_is_declared_with_its_help_and_check() -> None:
    for f in fields(TrainConfig):
        assert f.metadata.get("kind") and f.metadata.get("help"), f.name
    assert tuple(TrainConfig.__dataclass_fields__["input"].metadata["choices"]) == INPUTS


def test_defaults_construct_and_mutable_defaults_are_not_shared() -> None:
    a, b = TrainConfig(), TrainConfig()
    assert (a.backbone, a.input, a.data) == ("hivt-64", "map", "synthetic")
    a.model_kwargs["dropout"] = 0.0
    assert b.model_kwargs == {}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"epochs": 0}, "TrainConfig.epochs must be a positive integer, got 0"),
        ({"batch_size": True}, "TrainConfig.batch_size must be a positive integer, got True"),
        ({"lr": -1.0}, "TrainConfig.lr must be a finite number >= 0, got -1.0"),
        ({"radius": 0.0}, "TrainConfig.radius must be a finite number > 0, got 0.0"),
        ({"input": "lanes"}, "TrainConfig.input must be one of \\('map', 'mapless'\\)"),
        ({"model_kwargs": "[]"}, "TrainConfig.model_kwargs must be a JSON object"),
        ({"data": ""}, "TrainConfig.data must be a non-empty string"),
    ],
)
def test_a_bad_field_is_refused_naming_it(kwargs: dict, message: str) -> None:
    with pytest.raises(UserError, match=f"^{message}"):
        TrainConfig(**kwargs)


def test_optional_fields_take_none() -> None:
    config = TrainConfig(val_data=None, limit=None, threads=None, init_from=None)
    assert config.limit is None and config.val_data is None


def test_check_config_checks_the_backbone_and_the_sources() -> None:
    config = TrainConfig(backbone="vectornet", data="synthetic:scenes=4")
    assert check_config(config) is config
    with pytest.raises(ValueError, match="unknown backbone 'hivt-32'"):
        check_config(TrainConfig(backbone="hivt-32"))
    with pytest.raises(ValueError, match="^data 'synthetic:planets=3': unknown parameter planets"):
        check_config(TrainConfig(data="synthetic:planets=3"))
    config.epochs = 0  # the fields are checked again
    with pytest.raises(UserError, match="TrainConfig.epochs"):
        check_config(config)


def test_a_map_model_needs_a_source_with_lanes() -> None:
    lanes = "data 'av1-csv:/x': av1-csv scenes have no lane nodes"
    with pytest.raises(ValueError, match=lanes):
        check_config(TrainConfig(data="av1-csv:/x"))
    check_config(TrainConfig(data="av1-csv:/x", input="mapless"))
    with pytest.raises(ValueError, match="^val_data 'av1-csv:/y'"):
        check_config(TrainConfig(val_data="av1-csv:/y"))
    check_config(TrainConfig(val_data="av1-csv:/y", input="mapless"))
    # a distilled run's map-based teacher reads the training data's lanes
    teacher = {"mapless_teacher": False}
    with pytest.raises(ValueError, match=lanes):
        check_config(TrainConfig(data="av1-csv:/x", input="mapless", distill=teacher))


def test_a_saved_config_lacking_a_field_reads_it_at_its_default() -> None:
    from fokd_pyg.training.config import with_defaults

    filled = with_defaults({"lr": 0.01, "backbone": "track-mlp"})
    assert filled["lr"] == 0.01 and filled["warmup_epochs"] == 0.0 and filled["epochs"] == 64
    assert "model_kwargs" not in filled  # a factory default is not invented
