"""
Re-identification: a detection that would start a new track resumes a recently lost one.

A confirmed track deleted by the tracker is kept, unpublished, for ``reid_window_s`` after it
was last seen. A detection no live track took that lies on such a lost track's predicted path
(its newest smoothed position moved on at its velocity for up to ``reid_velocity_horizon_s``,
then held, within a gate that grows with the gap) and has a consistent radius resumes that
track: its id, its history (the gap filled like any gap of missed scans) and its confirmed
status. A missed coasting track is resumed the same way (the wider gate of a track seen again).
The pairs are assigned by the Hungarian method on the distance in units of each pair's gate.
Why these choices: docs/design/tracking.md, "Re-identification". No rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from koopman_nav.tracking.visibility import sphere_overlaps
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

UNASSOCIABLE = 1e9  # [-] cost of a pair outside its gate (never chosen over a real pair)


class Lost(Protocol):
    """What re-identification reads of a lost track."""

    last_seen_s: float

    def predict(self, t: float) -> NDArray[np.float64]: ...  # constant velocity

    def radius(self) -> float: ...


def reidentify(t: float, lost: Sequence[Lost], centres: NDArray[np.float64],
               radii: NDArray[np.float64], gate_m: float, gate_growth_m_s: float,
               radius_tolerance_m: float, velocity_horizon_s: float
               ) -> list[tuple[int, int]]:
    """
    Return the (lost index, detection index) pairs to resume.

    Args:
    ----
    t: the scan time [s].
    lost: the lost tracks, each predicted through its gap at constant velocity for at most
        ``velocity_horizon_s``, then held (movers turn and bounce: over a gap of seconds the
        last position predicts better than the last velocity).
    centres: (M, 3) [m]: the detections no live track took.
    radii: (M,) [m]: their radii.
    gate_m: the gate [m] of a track lost for no time.
    gate_growth_m_s: the gate's growth per second since the track was last seen [m/s].
    radius_tolerance_m: the largest |detection radius - track radius| [m].
    velocity_horizon_s: the longest extrapolation at the track's velocity [s].

    """
    if not lost or centres.shape[0] == 0:
        return []
    gaps_s = np.array([t - track.last_seen_s for track in lost])
    predicted = np.array([track.predict(track.last_seen_s + min(gap, velocity_horizon_s))
                          for track, gap in zip(lost, gaps_s)])  # (L, 3)
    gates = gate_m + gate_growth_m_s * np.maximum(gaps_s, 0.0)
    track_radii = np.array([track.radius() for track in lost])
    distances = np.linalg.norm(predicted[:, None, :] - centres[None, :, :], axis=2)
    inside = (distances <= gates[:, None]) & (
        np.abs(track_radii[:, None] - radii[None, :]) <= radius_tolerance_m)
    if not inside.any():
        return []
    cost = np.where(inside, distances / gates[:, None], UNASSOCIABLE)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if inside[r, c]]


def merged_clusters(predicted: NDArray[np.float64], track_radii: NDArray[np.float64],
                    centres: NDArray[np.float64], radii: NDArray[np.float64],
                    min_excess_m: float) -> NDArray[np.bool_]:
    """
    Flag the detections (M,) that are the merged cluster of two or more tracked obstacles.

    A detection whose sphere intersects two or more of the tracks' predicted spheres
    (``predicted`` (T, 3), ``track_radii`` (T,) [m]) and is larger than each of them by more
    than ``min_excess_m`` [m]: the cluster of two crossing obstacles, whose centre is neither's.
    """
    overlaps = sphere_overlaps(predicted, track_radii, centres, radii)  # (T, M)
    larger = radii[None, :] > track_radii[:, None] + min_excess_m
    return (overlaps.sum(axis=0) >= 2) & np.all(larger | ~overlaps, axis=0)
