"""Shared fixtures of the synthetic-town tests: one source and its scenes, built once."""

from __future__ import annotations

import pytest

from fokd_pyg.data.synthetic import SyntheticTown
from fokd_pyg.scene import Scene


@pytest.fixture(scope="session")
def town() -> SyntheticTown:
    """200 scenes of seed 3 (its road networks are built on first use and kept)."""
    return SyntheticTown(scenes=200, seed=3)


@pytest.fixture(scope="session")
def scenes(town: SyntheticTown) -> list[Scene]:
    """Every scene of :func:`town`, in order."""
    return [town[i] for i in range(len(town))]
