"""Re-identification: tracks keep their identity through occlusions, passes and crossings."""

from __future__ import annotations

from types import SimpleNamespace

from koopman_nav.pipeline import ObstaclePredictors
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.tracking import Tracker, TrackerConfig, TrackStatus
from koopman_nav.tracking.visibility import merged
import numpy as np
import pytest

TS = 0.2  # [s]
OFF = {'reid_window_s': 0.0, 'merge_hides': False}  # the tracker before re-identification
DRIFT_M_S = 0.5  # [m/s] speed of the sphere that passes out of view


def _dets(centres, radii=None):
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    radii = np.full(len(centres), 0.5) if radii is None else np.asarray(radii, dtype=float)
    return SimpleNamespace(centres=centres, radii=radii)


def _overhead_pass(config, hidden_s, reappear=None, radius=0.5):
    """
    Track a sphere drifting along x at 0.5 m/s, out of view (2 m under the sensor) for hidden_s.

    Seen for 2 s, then out of the +-15 deg beams (nothing detected) for ``hidden_s`` (longer
    than ``unseen_delete_after_s``: the track is deleted), then detected again on its path, or
    at ``reappear`` (a function of t), with ``radius`` (0.5 m before). Returns the tracker and
    the scans' tracks.
    """
    tracker = Tracker(config)
    seen_scans, hidden_scans = 10, int(round(hidden_s / TS))
    scans = []
    for k in range(seen_scans + hidden_scans + 5):
        t = k * TS
        centre = np.array([-1.0 + DRIFT_M_S * t, 0.0, 2.0])
        sensor = np.array([centre[0] if seen_scans <= k < seen_scans + hidden_scans else -10.0,
                           0.0, 4.0 if seen_scans <= k < seen_scans + hidden_scans else 2.0])
        if seen_scans <= k < seen_scans + hidden_scans:
            detections = _dets(np.zeros((0, 3)))
        elif k >= seen_scans + hidden_scans:
            detections = _dets([centre if reappear is None else reappear(t)], [radius])
        else:
            detections = _dets([centre])
        scans.append(tracker.update(t, detections, sensor))
    return tracker, scans


def test_an_obstacle_out_of_view_longer_than_the_coast_keeps_its_id():
    config = TrackerConfig()
    hidden_s = config.unseen_delete_after_s + 1.0
    assert hidden_s < config.reid_window_s
    tracker, scans = _overhead_pass(config, hidden_s)
    assert all(not any(t.confirmed for t in tracks) for tracks in scans[-6:-5])  # deleted
    final = [t for t in scans[-1] if t.confirmed]
    assert [t.track_id for t in final] == [1] and tracker.stats.tracks_created == 1
    assert tracker.stats.tracks_reidentified == 1
    # Resumed confirmed at its first detection (a new track needs confirm_hits).
    resumed = next(tracks for tracks in scans[10:] if tracks)
    assert resumed[0].track_id == 1 and resumed[0].status is TrackStatus.CONFIRMED
    # The old tracker gives the reappearing obstacle a new id.
    _, old = _overhead_pass(TrackerConfig(**OFF), hidden_s)
    assert [t.track_id for t in old[-1]] == [2]


def test_a_resumed_track_has_a_continuous_history_for_the_predictor():
    config = TrackerConfig()
    hidden_s = config.unseen_delete_after_s + 1.0
    prediction = KoopmanConfig()
    assert hidden_s > prediction.max_gap_s  # a gap the predictor would restart after
    tracker = Tracker(config)
    predictors = ObstaclePredictors(15, prediction)
    _, scans = _overhead_pass(config, hidden_s)
    for k, tracks in enumerate(scans):
        predictors.update(k * TS, tracks)
    track = scans[-1][0]
    np.testing.assert_allclose(np.diff(track.times_s), TS)  # the gap filled on the grid
    assert track.times_s.size == len(scans)
    np.testing.assert_allclose(np.diff(track.raw_positions[:, 0]), DRIFT_M_S * TS, atol=1e-9)
    predictor = predictors.predictor(track.track_id)
    assert predictor.sample_count == track.times_s.size  # one history, not restarted
    assert predictor.fallback_reason != 'history restarted after a gap'
    del tracker


def test_a_new_obstacle_far_from_the_predicted_path_gets_a_new_id():
    config = TrackerConfig()
    hidden_s = config.unseen_delete_after_s + 1.0
    far = 5.0 + config.reid_gate_m + config.reid_gate_growth_m_s * (hidden_s + TS)
    tracker, scans = _overhead_pass(config, hidden_s,
                                    reappear=lambda t: [-1.0 + DRIFT_M_S * t, far, 2.0])
    assert [t.track_id for t in scans[-1]] == [2] and tracker.stats.tracks_reidentified == 0
    # On the path but of another size: not the same obstacle either.
    tracker, scans = _overhead_pass(
        config, hidden_s, radius=0.5 + 2.0 * config.reid_radius_tolerance_m)
    assert [t.track_id for t in scans[-1]] == [2] and tracker.stats.tracks_reidentified == 0


def test_a_lost_track_is_resumable_only_within_the_window():
    config = TrackerConfig(reid_window_s=5.0)
    _, scans = _overhead_pass(config, config.reid_window_s + 1.0)
    assert [t.track_id for t in scans[-1]] == [2]


SPEED_M_S = 0.5  # [m/s] of each crossing sphere
CLUSTER_GAP_M = 0.7  # [m] surfaces closer than this merge into one cluster (cluster_eps_m)


def _crossing(config):
    """
    Two spheres (radius 0.5 m) crossing head-on at 0.5 m/s each, 0.3 m apart laterally.

    Seen from 10 m aside. While their surfaces are closer than :data:`CLUSTER_GAP_M` perception
    sees one cluster: one detection at their midpoint, with a radius that encloses both (for
    1.7 s). Returns the tracker, the time merged and, per scan, (true centres, merged or not,
    confirmed tracks).
    """
    tracker = Tracker(config)
    sensor = np.array([0.0, -10.0, 2.0])
    history = []
    merged_s = 0.0
    for k in range(100):
        t = k * TS
        x = SPEED_M_S * (t - 10.0)  # they meet at t = 10 s
        truth = np.array([[x, 0.15, 2.0], [-x, -0.15, 2.0]])
        together = np.linalg.norm(truth[0] - truth[1]) - 1.0 < CLUSTER_GAP_M
        if together:
            centre = truth.mean(axis=0)
            detections = _dets([centre], [0.5 + float(np.linalg.norm(truth[0] - centre))])
            merged_s += TS
        else:
            detections = _dets(truth)
        tracks = tracker.update(t, detections, sensor)
        history.append((truth, together, [track for track in tracks if track.confirmed]))
    return tracker, merged_s, history


def test_two_crossing_obstacles_whose_clusters_merge_keep_their_ids_without_a_new_track():
    """Re-identification alone (the default): no new id, though the two may swap theirs."""
    tracker, _, history = _crossing(TrackerConfig())
    assert tracker.stats.tracks_created == 2 and tracker.stats.tracks_reidentified >= 1
    assert sorted(t.track_id for t in history[-1][2]) == [1, 2]
    old, _, _ = _crossing(TrackerConfig(**OFF))
    assert old.stats.tracks_created > 2


def test_two_crossing_obstacles_whose_clusters_merge_keep_their_own_ids():
    """With merge_hides the merged cluster updates neither: each keeps its own id."""
    config = TrackerConfig(merge_hides=True)
    tracker, merged_s, history = _crossing(config)
    assert merged_s > config.delete_after_s  # one detection for longer than delete_after_s
    owners = {}
    for truth, together, tracks in history[5:]:
        for track in tracks:
            if track.status is TrackStatus.CONFIRMED and not together:
                gaps = np.linalg.norm(truth - track.position, axis=1)
                if gaps.min() < 0.3:
                    owners.setdefault(track.track_id, set()).add(int(np.argmin(gaps)))
    assert tracker.stats.tracks_created == 2  # the ids 1 and 2 throughout
    assert sorted(owners) == [1, 2] and all(len(o) == 1 for o in owners.values())
    assert owners[1] != owners[2]  # not swapped
    _, _, final = history[-1]
    assert sorted(t.track_id for t in final) == [1, 2]
    # The old tracker loses one of them at the merge and gives it a new id after.
    old, _, _ = _crossing(TrackerConfig(**OFF))
    assert old.stats.tracks_created > 2


def test_merged_counts_a_sphere_overlapping_a_detection():
    hits = merged([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], [0.5, 0.5], [[0.8, 0.0, 0.0]], [0.5])
    assert hits.tolist() == [True, False]
    assert merged(np.zeros((0, 3)), [], [[0.0, 0.0, 0.0]], [1.0]).shape == (0,)
    assert merged([[0.0, 0.0, 0.0]], [0.5], np.zeros((0, 3)), []).tolist() == [False]


@pytest.mark.parametrize('suppress', [True, False])
def test_a_split_cluster_starts_a_track_only_without_fragment_suppression(suppress):
    tracker = Tracker(TrackerConfig(suppress_fragments=suppress))
    for k in range(5):
        tracker.update(k * TS, _dets([[0.0, 0.0, 2.0]]))
    for k in range(5, 10):  # a second cluster of the same sphere, overlapping it
        tracker.update(k * TS, _dets([[0.0, 0.0, 2.0], [0.6, 0.0, 2.0]], [0.5, 0.3]))
    assert len([t for t in tracker.tracks if t.confirmed]) == (1 if suppress else 2)
    assert (tracker.stats.fragments > 0) == suppress


@pytest.mark.parametrize('key, value', [
    ('reid_window_s', -1.0), ('reid_window_s', float('nan')), ('reid_gate_m', 0.0),
    ('reid_gate_growth_m_s', -0.1), ('reid_radius_tolerance_m', 0.0), ('merge_hides', 1),
])
def test_reid_config_validation_names_the_key(key, value):
    with pytest.raises(ValueError, match=key):
        TrackerConfig(**{key: value})
