"""Tests for fokd_pyg/data/av2_submission.py: ``fokd predict`` writes a submission that
av2's own ChallengeSubmission reads back, with every scored track in the city frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fokd_pyg.cli import main

pytest.importorskip("av2")


def test_predict_writes_a_challenge_submission(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission

    from fokd_pyg.data.argoverse2 import Argoverse2
    from fokd_pyg.data.av2_submission import SCORED_CATEGORIES

    root = shared_data / "argoverse2" / "motion_forecasting"
    data = f"av2:{root}"
    common = ["--quiet", "--cache-dir", str(tmp_path / "cache"), "--preprocess-workers", "0"]
    args = ["train", "--backbone", "track-mlp", "--input", "mapless", "--data", data,
            "--epochs", "1", "--out", str(tmp_path / "run"), "--threads", "1"]  # fmt: skip
    assert main([*args, *common]) == 0
    out = tmp_path / "submission.parquet"
    assert main(["predict", "--ckpt", str(tmp_path / "run" / "last.pt"), "--data", data,
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    submission = ChallengeSubmission.from_parquet(out)
    scenario = Argoverse2(root).scenario(0)
    scene = scenario.scene
    scored = {
        t for t, c in zip(scenario.track_ids, scenario.category) if int(c) in SCORED_CATEGORIES
    }
    ((scenario_id, (prob, tracks)),) = submission.predictions.items()
    assert scene.scene_id == f"av2-{scenario_id}"
    assert set(tracks) <= scored and scenario.track_ids[scene.focal] in tracks
    assert np.isclose(prob.sum(), 1.0) and prob.shape == (6,)
    focal = tracks[scenario.track_ids[scene.focal]]
    assert focal.shape == (6, 60, 2)
    now = scene.positions[scene.focal, scene.historical_steps - 1]  # city frame
    assert np.linalg.norm(focal[:, 0] - now, axis=-1).max() < 20.0  # first step near it
    # the scene marks its scored tracks, and eval scores them all with --agents scored
    assert scene.scored is not None and scene.scored.sum() == len(scored) >= 1
    assert scene.scored[scene.focal]
    ckpt = str(tmp_path / "run" / "last.pt")
    rows = {}
    for agents in ("focal", "scored"):
        capsys.readouterr()
        argv = ["eval", "--ckpt", ckpt, "--data", data, "--json", "--agents", agents]
        assert main([*argv, "--quiet", "--cache-dir", str(tmp_path / "cache")]) == 0
        rows[agents] = next(iter(json.loads(capsys.readouterr().out).values()))
    assert all(np.isfinite(v) for v in rows["scored"].values())
    if scene.scored.sum() > 1:  # more agents scored than the focal one: other numbers
        assert rows["scored"] != rows["focal"]
    bad = main(["predict", "--ckpt", str(tmp_path / "run" / "last.pt"), "--data",
                "synthetic:scenes=2", "--out", str(out)])  # fmt: skip
    assert bad == 2
