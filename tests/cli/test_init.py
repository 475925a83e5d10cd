"""Tests for fokd_pyg/cli/__init__.py: one line for a user's mistake, tracebacks with
--debug, and ``python -m fokd_pyg.cli``."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fokd_pyg.cli import main


def test_a_mistake_is_one_line_and_debug_shows_the_traceback(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["data", "stats", "synthetic:sed=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fokd: error: ") and err.count("\n") == 1 and "sed" in err
    with pytest.raises(ValueError, match="sed"):
        main(["--debug", "data", "stats", "synthetic:sed=1"])


def test_python_m_runs_the_command() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "fokd_pyg.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and "usage: fokd" in done.stdout
