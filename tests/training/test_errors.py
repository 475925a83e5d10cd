"""Tests for fokd_pyg/training/errors.py: the errors a person fixes are one family, all
ValueErrors, so that the command line reports them, and the registries' errors, alike."""

from __future__ import annotations

import pytest

from fokd_pyg.training import errors
from fokd_pyg.training.errors import CheckpointError, NonFiniteLoss, RunConflict, UserError


@pytest.mark.parametrize("cls", [RunConflict, CheckpointError, NonFiniteLoss])
def test_every_run_error_is_a_user_error(cls: type[UserError]) -> None:
    assert issubclass(cls, UserError) and issubclass(cls, ValueError)
    with pytest.raises(UserError, match="^--out runs/a: why$"):
        raise cls("--out runs/a: why")


def test_the_family_is_exported_and_distinct() -> None:
    assert set(errors.__all__) == {"CheckpointError", "NonFiniteLoss", "RunConflict", "UserError"}
    assert not issubclass(RunConflict, CheckpointError)
    assert not issubclass(CheckpointError, RunConflict)
    assert not issubclass(NonFiniteLoss, (RunConflict, CheckpointError))
