"""
Multi-obstacle tracker: detections to obstacles with ids and histories (paper, Section V).

Every scan the detections are associated with the live tracks by the Hungarian method
(``scipy.optimize.linear_sum_assignment``) on the distance to each track's constant-velocity
predicted position, pairs beyond the gate rejected; the gate widens while a track is unseen, so
fast movers keep their id. A track is tentative until ``confirm_hits`` consecutive hits, then
confirmed; coasting when missed; deleted once it has been missed for ``delete_after_s`` while it
could have been seen (a tentative track at its first miss). Ids count up from 1 and are never
reused.

Visibility: given the sensor's pose at the scan (``update(..., sensor_position=...)``), a missed
track whose constant-velocity predicted sphere lies wholly outside the LiDAR's field of view
(:func:`koopman_nav.tracking.visibility.out_of_view`: above or below the vertical field of view,
beyond the range or inside the self filter) was not missed but hidden, e.g. an obstacle the UAV
passes under; that time does not count towards ``delete_after_s``, and the track coasts (it is
still published and predicted) until ``unseen_delete_after_s`` after it was last seen, its
radius grown by ``hidden_radius_growth_m_s`` per second hidden (the unseen obstacle may stray
from its predicted path). Seen again within the gate, which keeps widening while it is unseen,
it keeps its id and its history (the gap interpolated) and its measured radius. Without a
sensor pose every miss counts, as before.

Identity (docs/design/tracking.md, "Re-identification"): a deleted confirmed track is kept,
unpublished, for ``reid_window_s``; a detection no live track took that lies on its predicted
path with a consistent radius resumes its id and history (:mod:`koopman_nav.tracking.reid`),
and so does one on the path of a missed coasting track beyond its association gate. A
detection that is the merged cluster of two tracked obstacles (``merge_hides``) updates neither
and starts no track: both coast through the merge, hidden. A detection no track took that
overlaps a track hit by another detection of the scan is a fragment of that obstacle
(``suppress_fragments``) and starts no track.

Each track keeps the paper's history buffer H (eq. EQ_vect_hist): one sample per period Ts on
a grid starting at its first detection, at most ``history_length`` samples (oldest dropped), a
gap of missed scans filled by linear interpolation once the track is seen again. The history is
Savitzky-Golay smoothed (koopman_nav.prediction.smoothing, equal to ``savgol_filter`` in
'interp' mode) and the radius is the median of the recent radii. Bad input (a time not after
the previous one, non-finite or non-positive detections, a malformed array, an empty scan) never
reaches a track: it is skipped and counted in :attr:`Tracker.stats`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
import math
from typing import Any

from koopman_nav.prediction.smoothing import smooth
from koopman_nav.tracking.config import TrackerConfig
from koopman_nav.tracking.reid import merged_clusters, reidentify
from koopman_nav.tracking.track import Track, TrackerStats, TrackStatus
from koopman_nav.tracking.visibility import IDENTITY_XYZW, merged, occluded, out_of_view
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

UNASSOCIABLE = 1e9  # [m] cost of a pair outside the gate (never chosen over a real pair)
_MIN_SAMPLE_SPACING_S = 1e-6  # [s] guards the velocity of two samples stamped alike


@dataclass
class _State:
    """The mutable state of one track."""

    track_id: int
    first_seen_s: float
    config: TrackerConfig
    status: TrackStatus = TrackStatus.TENTATIVE
    last_seen_s: float = 0.0
    hits: int = 0
    streak: int = 0
    hidden_s: float = 0.0  # time [s] out of the sensor's view since last seen
    slot: int = 0
    slots: deque = field(default_factory=deque)
    samples: deque = field(default_factory=deque)
    radii: deque = field(default_factory=deque)
    smoothed: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    velocity: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.slots = deque(maxlen=self.config.history_length)
        self.samples = deque(maxlen=self.config.history_length)
        self.radii = deque(maxlen=self.config.radius_window)

    def predict(self, t: float) -> NDArray[np.float64]:
        """Constant-velocity position (3,) [m] at time ``t``."""
        return self.smoothed[-1] + self.velocity * (t - self.last_seen_s)

    def add(self, t: float, centre: NDArray[np.float64], radius: float) -> None:
        """Append a detection at grid slot round((t - first_seen) / Ts), filling gaps."""
        ts = self.config.ts
        slot = int(round((t - self.first_seen_s) / ts))
        if self.samples and slot <= self.slots[-1]:
            self.samples[-1] = centre
        else:
            if self.samples:
                last_slot, last = self.slots[-1], self.samples[-1]
                for missing in range(last_slot + 1, slot):
                    weight = (missing - last_slot) / (slot - last_slot)
                    self.slots.append(missing)
                    self.samples.append(last + weight * (centre - last))
            self.slots.append(slot)
            self.samples.append(centre)
        self.radii.append(radius)
        self.last_seen_s = t
        self.hidden_s = 0.0
        self.hits += 1
        self.streak += 1
        raw = np.array(self.samples)
        self.smoothed = smooth(raw, self.config.savgol_window, self.config.savgol_polyorder)
        lag = min(self.config.velocity_window, raw.shape[0] - 1)
        self.velocity = ((self.smoothed[-1] - self.smoothed[-1 - lag]) / (lag * ts)
                         if lag > 0 else np.zeros(3))

    def snapshot(self) -> Track:
        """Return the frozen view of this track."""
        times = self.first_seen_s + self.config.ts * np.array(self.slots, dtype=np.float64)
        return Track(self.track_id, self.status, self.first_seen_s, self.last_seen_s, self.hits,
                     times, self.smoothed.copy(), np.array(self.samples),
                     self.smoothed[-1].copy(), self.velocity.copy(),
                     self.radius() + self.config.hidden_radius_growth_m_s * self.hidden_s)

    def radius(self) -> float:
        """Return the robust radius [m]: the median of the recent ones."""
        return float(np.median(np.array(self.radii)))


class Tracker:
    """
    Associates detections over time and keeps a smoothed history per obstacle.

    Args:
    ----
    config: the tracker parameters (default: TrackerConfig()).

    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.stats = TrackerStats()
        self._tracks: list[_State] = []
        self._lost: list[_State] = []  # deleted confirmed tracks, resumable (reid_window_s)
        self._next_id = 1
        self._last_t = -math.inf

    @property
    def tracks(self) -> list[Track]:
        """Return snapshots of the live tracks, by id: tentative, confirmed and coasting ones."""
        return [state.snapshot() for state in self._tracks]

    def update(self, t: float, detections: Any, sensor_position: ArrayLike | None = None,
               sensor_orientation: ArrayLike | None = None) -> list[Track]:
        """
        Feed one scan's detections.

        Args:
        ----
        t: the scan time [s]; must be later than the previous accepted update.
        detections: anything with ``centres`` (M, 3) [m, map] and ``radii`` (M,) [m], e.g.
            :class:`koopman_nav.perception.Detections`.
        sensor_position: (3,) the LiDAR's position [m, map] at ``t``, or None: then every
            missed track counts as missed (no visibility check). A malformed pose is ignored
            and counted (``stats.invalid_poses``).
        sensor_orientation: (4,) the LiDAR's attitude (quaternion x, y, z, w) in ``map`` at
            ``t``; None: level.

        Returns
        -------
        The live tracks after the update (bad input leaves them unchanged).

        """
        if not (isinstance(t, (int, float)) and math.isfinite(t)) or t <= self._last_t:
            self.stats.skipped_times += 1
            return self.tracks
        try:
            centres = np.asarray(detections.centres, dtype=np.float64)
            radii = np.asarray(detections.radii, dtype=np.float64)
        except (AttributeError, TypeError, ValueError):
            self.stats.malformed_inputs += 1
            return self.tracks
        if centres.ndim != 2 or centres.shape[1] != 3 or radii.shape != (centres.shape[0],):
            self.stats.malformed_inputs += 1
            return self.tracks
        pose = self._sensor_pose(sensor_position, sensor_orientation)
        valid = np.all(np.isfinite(centres), axis=1) & np.isfinite(radii) & (radii > 0.0)
        self.stats.invalid_detections += int((~valid).sum())
        centres, radii = centres[valid], radii[valid]
        elapsed_s = float(t) - self._last_t
        self._last_t = float(t)
        self.stats.updates += 1
        if centres.shape[0] == 0:
            self.stats.empty_scans += 1
            self._account_hidden(t, elapsed_s, range(len(self._tracks)), pose, centres, radii)
            self._expire(t, scanned=False)
            return self.tracks
        clusters = self._merged_clusters(t, centres, radii)
        matched_tracks, matched_detections = self._associate(t, centres, clusters)
        for track_index, detection_index in zip(matched_tracks, matched_detections):
            state = self._tracks[track_index]
            state.add(t, centres[detection_index], float(radii[detection_index]))
            if state.status is TrackStatus.COASTING or (
                    state.status is TrackStatus.TENTATIVE
                    and state.streak >= self.config.confirm_hits):
                state.status = TrackStatus.CONFIRMED
        hit = set(matched_tracks)
        missed = [index for index in range(len(self._tracks)) if index not in hit]
        for index in missed:
            state = self._tracks[index]
            state.streak = 0
            if state.status is TrackStatus.CONFIRMED:
                state.status = TrackStatus.COASTING
        self._account_hidden(t, elapsed_s, missed, pose, centres, radii, clusters)
        taken = [self._tracks[index] for index in matched_tracks]
        missed_states = [self._tracks[index] for index in missed]
        self._expire(t)
        fresh = sorted(set(range(centres.shape[0])) - set(matched_detections)
                       - set(np.flatnonzero(clusters).tolist()))
        if self.config.suppress_fragments and fresh and taken:
            fragment = merged(centres[fresh], radii[fresh],
                              np.array([state.samples[-1] for state in taken]),
                              np.array([state.radius() for state in taken]))
            self.stats.fragments += int(fragment.sum())
            fresh = [index for index, drop in zip(fresh, fragment) if not drop]
        fresh = self._reidentify(t, fresh, missed_states, centres, radii)
        for index in fresh:
            state = _State(self._next_id, float(t), self.config)
            state.add(t, centres[index], float(radii[index]))
            if state.streak >= self.config.confirm_hits:
                state.status = TrackStatus.CONFIRMED
            self._tracks.append(state)
            self._next_id += 1
            self.stats.tracks_created += 1
        return self.tracks

    def _reidentify(self, t: float, fresh: list[int], missed: list[_State],
                    centres: NDArray[np.float64], radii: NDArray[np.float64]) -> list[int]:
        """
        Resume lost and missed coasting tracks with the unassociated detections ``fresh``.

        Returns the detections left to start new tracks (:mod:`koopman_nav.tracking.reid`).
        """
        cfg = self.config
        self._lost = [state for state in self._lost
                      if t - state.last_seen_s <= cfg.reid_window_s]
        live = {id(state) for state in self._tracks}
        coasting = [state for state in missed
                    if state.status is TrackStatus.COASTING and id(state) in live]
        candidates = coasting + self._lost
        if not fresh or not candidates or cfg.reid_window_s <= 0.0:
            return fresh
        pairs = reidentify(t, candidates, centres[fresh], radii[fresh], cfg.reid_gate_m,
                           cfg.reid_gate_growth_m_s, cfg.reid_radius_tolerance_m,
                           cfg.reid_velocity_horizon_s)
        taken = set()
        for candidate, column in pairs:
            state, index = candidates[candidate], fresh[column]
            state.add(t, centres[index], float(radii[index]))
            state.status = TrackStatus.CONFIRMED
            if candidate >= len(coasting):
                self._lost.remove(state)
                self._tracks.append(state)
            taken.add(index)
            self.stats.tracks_reidentified += 1
        self._tracks.sort(key=lambda state: state.track_id)
        return [index for index in fresh if index not in taken]

    def _sensor_pose(self, position: ArrayLike | None, orientation: ArrayLike | None
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """
        Return the validated sensor pose (position (3,), quaternion (4,)), or None.

        None when none was given, or when it is malformed (counted).
        """
        if position is None:
            return None
        try:
            position = np.asarray(position, dtype=np.float64)
            orientation = np.asarray(IDENTITY_XYZW if orientation is None else orientation,
                                     dtype=np.float64)
        except (TypeError, ValueError):
            self.stats.invalid_poses += 1
            return None
        if (position.shape != (3,) or orientation.shape != (4,)
                or not np.all(np.isfinite(position)) or not np.all(np.isfinite(orientation))
                or not np.linalg.norm(orientation) > 0.0):
            self.stats.invalid_poses += 1
            return None
        return position, orientation

    def _account_hidden(self, t: float, elapsed_s: float, missed: Iterable[int],
                        pose: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
                        detected_centres: NDArray[np.float64],
                        detected_radii: NDArray[np.float64],
                        clusters: NDArray[np.bool_] | None = None) -> None:
        """
        Add ``elapsed_s`` [s] to the hidden time of each missed track that could not be seen.

        That is a track whose predicted sphere at ``t`` is out of the sensor's view, or
        (``occlusion_hides``) behind one of this scan's detections, or inside one of its
        merged ``clusters`` (nothing without a pose).
        """
        states = [self._tracks[index] for index in missed]
        if pose is None or not states:
            return
        cfg = self.config
        centres = np.array([state.predict(t) for state in states])
        radii = np.array([state.radius() for state in states])
        hidden = out_of_view(centres, radii, pose[0], pose[1], cfg.sensor_vertical_fov_deg,
                             cfg.sensor_min_range_m, cfg.sensor_max_range_m)
        if cfg.occlusion_hides:
            hidden |= occluded(centres, radii, pose[0], detected_centres, detected_radii)
        if clusters is not None and clusters.any():
            hidden |= merged(centres, radii, detected_centres[clusters], detected_radii[clusters])
        for state, is_hidden in zip(states, hidden):
            if is_hidden:
                state.hidden_s += elapsed_s
                if state.status is not TrackStatus.TENTATIVE:
                    self.stats.hidden_misses += 1

    def _merged_clusters(self, t: float, centres: NDArray[np.float64],
                         radii: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Flag the detections (M,) that are merged clusters (``merge_hides``)."""
        states = [state for state in self._tracks if state.status is not TrackStatus.TENTATIVE]
        if not self.config.merge_hides or len(states) < 2 or centres.shape[0] == 0:
            return np.zeros(centres.shape[0], dtype=bool)
        return merged_clusters(np.array([state.predict(t) for state in states]),
                               np.array([state.radius() for state in states]), centres, radii,
                               self.config.merge_min_excess_m)

    def _associate(self, t: float, centres: NDArray[np.float64],
                   excluded: NDArray[np.bool_] | None = None) -> tuple[list[int], list[int]]:
        """
        Hungarian assignment of detections (M, 3) to tracks within each track's gate.

        The ``excluded`` detections (M,) are assigned to none.
        """
        if not self._tracks:
            return [], []
        predicted = np.array([state.predict(t) for state in self._tracks])  # (T, 3)
        unseen_s = np.array([t - state.last_seen_s for state in self._tracks])
        gates = self.config.gate_m + self.config.gate_growth_m_s * np.maximum(
            unseen_s - self.config.ts, 0.0)
        distances = np.linalg.norm(predicted[:, None, :] - centres[None, :, :], axis=2)
        inside = distances <= gates[:, None]
        if excluded is not None:
            inside &= ~excluded[None, :]
        rows, cols = linear_sum_assignment(np.where(inside, distances, UNASSOCIABLE))
        keep = inside[rows, cols]
        return rows[keep].tolist(), cols[keep].tolist()

    def _expire(self, t: float, scanned: bool = True) -> None:
        """
        Delete the tracks that are gone.

        Tracks missed for longer than delete_after_s while they could be seen, or unseen for
        longer than unseen_delete_after_s, and, after a scanned update, tentative tracks it
        missed (an empty scan is no evidence against them).
        """
        alive = []
        for state in self._tracks:
            missed_tentative = (scanned and state.status is TrackStatus.TENTATIVE
                                and state.last_seen_s < t)
            unseen_s = t - state.last_seen_s
            if (missed_tentative or unseen_s - state.hidden_s > self.config.delete_after_s
                    or unseen_s > self.config.unseen_delete_after_s):
                self.stats.tracks_deleted += 1
                if state.status is not TrackStatus.TENTATIVE and self.config.reid_window_s > 0:
                    self._lost.append(state)
            else:
                alive.append(state)
        self._tracks = alive


def tracks_from_rows(rows: ArrayLike, stamp_s: float) -> list[Track]:
    """
    Tracks rebuilt from the rows the ``obstacle_tracker`` node publishes on /obstacles/tracks.

    The inverse of that node's serialisation, for the planner side of the topic.

    Args:
    ----
    rows: (N, 6) rows [id, age_s, x, y, z, radius], one per buffered smoothed sample of every
        confirmed track, each track's samples oldest first; age_s = stamp_s - sample time [s].
    stamp_s: the message stamp [s].

    Returns
    -------
    One confirmed :class:`Track` per id, in order of first appearance; its raw history is the
    smoothed one (the topic carries only that).

    Raises
    ------
    ValueError: rows of the wrong shape or with non-finite values.

    """
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 6:
        raise ValueError(f'track rows: expected shape (N, 6), got {rows.shape}')
    if not np.all(np.isfinite(rows)):
        raise ValueError('track rows: expected finite values')
    tracks = []
    for track_id in dict.fromkeys(rows[:, 0].astype(int)):
        own = rows[rows[:, 0].astype(int) == track_id]
        times_s = stamp_s - own[:, 1]
        positions = own[:, 2:5]
        if times_s.size > 1:
            velocity = (positions[-1] - positions[-2]) / max(times_s[-1] - times_s[-2],
                                                             _MIN_SAMPLE_SPACING_S)
        else:
            velocity = np.zeros(3)
        tracks.append(Track(track_id=int(track_id), status=TrackStatus.CONFIRMED,
                            first_seen_s=float(times_s[0]), last_seen_s=float(times_s[-1]),
                            hits=int(times_s.size), times_s=times_s, positions=positions,
                            raw_positions=positions, position=positions[-1], velocity=velocity,
                            radius=float(own[-1, 5])))
    return tracks


def tracks_to_rows(tracks: Iterable[Track], stamp_s: float) -> NDArray[np.float64]:
    """
    Return the rows the ``obstacle_tracker`` node publishes on /obstacles/tracks.

    The inverse of :func:`tracks_from_rows`: (N, 6) rows [id, age_s, x, y, z, radius], one per
    buffered smoothed sample of each track in ``tracks`` (the caller picks them, e.g. the
    confirmed ones), each track's samples oldest first; age_s = ``stamp_s`` - sample time [s].
    No track gives (0, 6).
    """
    rows = [np.column_stack([np.full(len(t.times_s), t.track_id), stamp_s - t.times_s,
                             t.positions, np.full(len(t.times_s), t.radius)])
            for t in tracks]
    return np.vstack(rows) if rows else np.zeros((0, 6))
