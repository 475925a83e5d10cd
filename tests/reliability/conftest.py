"""Fixtures of the reliability tests: a tiny scene folder, the flags of a fast run, a
trained teacher, and ``fokd`` run in-process with its exit status and output."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import pytest

from fokd_pyg.cli import main


class Result(NamedTuple):
    """What one ``fokd`` call did."""

    status: int
    out: str
    err: str

    def error(self) -> str:
        """The error line of a refused call: exit status 2 and exactly one
        ``fokd: error:`` line, no traceback."""
        assert self.status == 2, self
        assert self.err.startswith("fokd: error: ") and self.err.count("\n") == 1, self.err
        return self.err

    def usage_error(self) -> str:
        """The error line of a flag value the parser refused (status 2, that one line)."""
        assert self.status == 2, self
        lines = self.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fokd"), self.err
        assert ": error: argument " in lines[0] and lines[0].endswith("lists the options)")
        return lines[0]


Fokd = Callable[..., Result]


@pytest.fixture()
def fokd(capsys: pytest.CaptureFixture[str]) -> Fokd:
    """``fokd(*argv) -> Result`` (exit status, stdout, stderr of that call only)."""

    def run(*argv: object) -> Result:
        capsys.readouterr()
        try:
            status = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse refuses a flag value
            status = exc.code if isinstance(exc.code, int) else 1
        captured = capsys.readouterr()
        return Result(status, captured.out, captured.err)

    return run


@pytest.fixture()
def data(tmp_path: Path, scene_folder: Callable[..., str]) -> str:
    """``scenes:DIR`` of 6 random scenes with lanes, 3 agents each."""
    return scene_folder(tmp_path / "scenes", 6, agents=3)


@pytest.fixture()
def fast(tmp_path: Path, data: str) -> list[str]:
    """Flags of a one-epoch track-mlp run on :func:`data` (no backbone, no --out)."""
    return [
        "--data", data, "--quiet", "--preprocess-workers", "0", "--batch-size", "4",
        "--epochs", "1", "--cache-dir", str(tmp_path / "cache"),
        "--model-kwargs", json.dumps({"embed_dim": 8}),
    ]  # fmt: skip


@pytest.fixture()
def teacher(tmp_path: Path, fast: list[str], fokd: Fokd) -> Path:
    """``last.pt`` of a trained map-based track-mlp teacher in ``tmp_path/teacher``."""
    result = fokd("train", "--backbone", "track-mlp", *fast, "--out", tmp_path / "teacher")
    assert result.status == 0, result.err
    return tmp_path / "teacher" / "last.pt"
