"""
The references that attribute failures: perception from the ground truth, and the oracle.

``--perception truth`` feeds the tracker detections made from the ground truth, with no LiDAR;
``--predictor oracle`` plans against the obstacles' true future centres and radii (with truth
perception, every obstacle within the LiDAR's range, no tracker at all). How they attribute a
failure: docs/monte_carlo.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from koopman_nav.evaluator.metrics import MATCH_GATE_M
from koopman_nav.pipeline import TrackPrediction
from koopman_nav.sim import World
from koopman_nav.tracking import Track
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class TruthDetections:
    """
    Detections made from the ground truth (``--perception truth``).

    ``centres`` (M, 3) [m, map] and ``radii`` (M,) [m], what
    :meth:`koopman_nav.tracking.Tracker.update` reads.
    """

    centres: NDArray[np.float64]
    radii: NDArray[np.float64]


def truth_detections(world: World, range_m: float) -> TruthDetections:
    """
    Detect every obstacle whose surface lies within ``range_m`` of the UAV centre.

    At its true centre and enclosing radius: perfect perception (no field of view, no
    occlusion).
    """
    truth = world.obstacles_truth()
    radii = world.enclosing_radii()
    near = (np.linalg.norm(truth.centers - world.uav.position, axis=1) - radii) <= range_m
    return TruthDetections(truth.centers[near], radii[near])


def oracle_predictions(world: World, t: float, ts: float, horizon_steps: int,
                       tracks: Sequence[Track] | None, range_m: float
                       ) -> list[TrackPrediction]:
    """
    Predict as the oracle: true future centres at t + mu Ts, mu = 0..H, and true radii.

    ``tracks`` None: every obstacle within ``range_m`` of the UAV (the oracle of perception,
    tracking and prediction; ids -1, -2, ... by scenario index). Otherwise one prediction per
    confirmed track: the true future of the obstacle nearest its position (within
    :data:`MATCH_GATE_M`), or the track held still when none is (clutter): the oracle of
    prediction only, on the tracks perception gives.
    """
    future = world.obstacles_future(t + ts * np.arange(horizon_steps + 1))  # (M, H + 1, 3)
    radii = world.enclosing_radii()
    if tracks is None:
        near = (np.linalg.norm(future[:, 0] - world.uav.position, axis=1) - radii) <= range_m
        return [TrackPrediction(-(index + 1), future[index], float(radii[index]))
                for index in np.flatnonzero(near)]
    predictions = []
    for track in tracks:
        if not track.confirmed:
            continue
        gaps = np.linalg.norm(future[:, 0] - track.position, axis=1) if len(radii) else (
            np.zeros(0))
        if gaps.size and gaps.min() <= MATCH_GATE_M:
            index = int(np.argmin(gaps))
            predictions.append(TrackPrediction(track.track_id, future[index],
                                               float(radii[index])))
        else:
            held = np.repeat(np.asarray(track.position)[None, :], horizon_steps + 1, axis=0)
            predictions.append(TrackPrediction(track.track_id, held, float(track.radius)))
    return predictions
