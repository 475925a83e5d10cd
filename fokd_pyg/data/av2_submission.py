"""Argoverse 2 motion-forecasting challenge submissions from a trained model.

The challenge scores every *scored* track of a scenario (av2 ``TrackCategory`` scored and
focal) with ``K`` trajectories of 60 steps in the city frame and one probability vector
per scenario (``ChallengeSubmission`` of ``av2.datasets.motion_forecasting.eval``). The
library's models predict each agent's modes with probabilities of its own; the scenario's
probabilities are those of its focal agent, and every scored track lists its modes in the
focal agent's order of mode index (a marginal model gives no joint ordering).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn
from tqdm.auto import tqdm

from fokd_pyg.data.argoverse2 import SCORED_CATEGORIES
from fokd_pyg.files import atomic_write
from fokd_pyg.predict import agent_predictions

__all__ = ["SCORED_CATEGORIES", "submission_predictions", "write_submission"]


def submission_predictions(
    model: nn.Module, source: Any, config: Any, progress: bool = True
) -> dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """``scenario id -> (probabilities [K], {track id: trajectories [K, 60, 2]})`` for every
    scenario of an :class:`~fokd_pyg.data.argoverse2.Argoverse2` source."""
    predictions = {}
    bar = tqdm(range(len(source)), desc="predict", disable=not progress, unit="scene", leave=False)
    for index in bar:
        scenario = source.scenario(index)
        scene = scenario.scene
        world, prob, track = agent_predictions(model, scene, config)
        rows = {int(t): r for r, t in enumerate(track)}
        focal = rows[scene.focal]
        tracks = {}
        for a, (track_id, category) in enumerate(zip(scenario.track_ids, scenario.category)):
            if int(category) in SCORED_CATEGORIES and a in rows:
                tracks[str(track_id)] = world[rows[a]]
        probabilities = prob[focal].astype(np.float64)
        probabilities = probabilities / probabilities.sum()
        scenario_id = str(scene.scene_id).removeprefix("av2-")
        predictions[scenario_id] = (probabilities, tracks)
    return predictions


def write_submission(
    model: nn.Module, source: Any, config: Any, out: str | os.PathLike[str], progress: bool = True
) -> Path:
    """Write ``out`` (parquet) with av2's ``ChallengeSubmission``, atomically."""
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission

    out = Path(out)
    submission = ChallengeSubmission(submission_predictions(model, source, config, progress))
    with atomic_write(out) as handle:
        submission.to_parquet(handle)  # type: ignore[arg-type]  # pandas takes a file too
    return out
