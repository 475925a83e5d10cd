"""The examples run end to end on tiny data and print the three-row table."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("script", ["hivt.py", "vectornet.py", "lanegcn.py", "densetnt.py"])
def test_example_trains_three_models_and_prints_the_table(script: str, tmp_path: Path) -> None:
    args = ["--data", "synthetic:scenes=6", "--val-data", "synthetic:scenes=4,seed=9",
            "--epochs", "1", "--out", str(tmp_path / "runs")]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    rows = [line.split()[0] for line in result.stdout.splitlines() if line.strip()]
    assert {"teacher", "mapless", "FOKD"} <= set(rows)
    assert "gap closed by FOKD" in result.stdout
    for run in ("teacher", "mapless", "fokd"):
        assert (tmp_path / "runs" / run / "last.pt").is_file()
