"""The snapshot of a track, its lifecycle and the tracker's counters (no rclpy)."""

from __future__ import annotations

from dataclasses import dataclass
import enum

import numpy as np
from numpy.typing import NDArray


class TrackStatus(enum.Enum):
    """The lifecycle of a track."""

    TENTATIVE = 'tentative'
    CONFIRMED = 'confirmed'
    COASTING = 'coasting'


@dataclass(frozen=True)
class Track:
    """
    A snapshot of one track.

    ``track_id`` (never reused); ``status``; ``first_seen_s``, ``last_seen_s`` [s]; ``hits``
    detections associated; ``times_s`` (L,) [s] the history grid (spacing Ts, oldest first);
    ``positions`` (L, 3) [m, map] the Savitzky-Golay smoothed history; ``raw_positions``
    (L, 3) [m] before smoothing; ``position`` (3,) [m] the newest smoothed sample;
    ``velocity`` (3,) [m/s]; ``radius`` [m] the robust (median) radius, grown by
    ``hidden_radius_growth_m_s`` per second the track has been out of the sensor's view.
    """

    track_id: int
    status: TrackStatus
    first_seen_s: float
    last_seen_s: float
    hits: int
    times_s: NDArray[np.float64]
    positions: NDArray[np.float64]
    raw_positions: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    radius: float

    @property
    def age_s(self) -> float:
        """Time [s] from the first to the last detection of the track."""
        return self.last_seen_s - self.first_seen_s

    @property
    def confirmed(self) -> bool:
        """Tell whether the track is confirmed or coasting (the ones published to the planner)."""
        return self.status is not TrackStatus.TENTATIVE


@dataclass
class TrackerStats:
    """
    Counters of :class:`Tracker`.

    ``updates`` accepted, ``skipped_times`` (time not after the previous update or not
    finite), ``malformed_inputs`` (arrays of the wrong shape), ``invalid_detections``
    (non-finite or non-positive rows dropped), ``empty_scans``, ``tracks_created``,
    ``tracks_deleted``, ``invalid_poses`` (sensor poses ignored: not 3 + 4 finite numbers),
    ``hidden_misses`` (a confirmed track missed while out of the sensor's view, one per
    track and scan), ``tracks_reidentified`` (lost or coasting tracks resumed by a detection
    that would have started a new track: :mod:`koopman_nav.tracking.reid`), ``fragments``
    (detections that started no track: a split cluster of an obstacle tracked this scan).
    """

    updates: int = 0
    skipped_times: int = 0
    malformed_inputs: int = 0
    invalid_detections: int = 0
    empty_scans: int = 0
    tracks_created: int = 0
    tracks_deleted: int = 0
    invalid_poses: int = 0
    hidden_misses: int = 0
    tracks_reidentified: int = 0
    fragments: int = 0
