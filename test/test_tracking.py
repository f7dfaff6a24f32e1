"""Tracker: ids kept through close passes and dropped scans, lifecycle, bad input counted."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import savgol_filter

from koopman_nav.perception import detect, Pose
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.sim import load_scenario, World
from koopman_nav.tracking import Tracker, TrackerConfig, TrackStatus

SCENARIOS = Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
TS = 0.2  # [s]
NOISE_M = 0.03  # [m] detection noise of the synthetic scenes


def _dets(centres, radii=None):
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    radii = np.full(len(centres), 0.5) if radii is None else np.asarray(radii, dtype=float)
    return SimpleNamespace(centres=centres, radii=radii)


def test_two_obstacles_passing_close_keep_their_ids(rng):
    tracker = Tracker()
    ids_by_side = {}
    for k in range(60):
        t = k * TS
        x = -6.0 + 1.0 * t  # [m] they cross at t = 6 s, 0.6 m apart
        truth = np.array([[x, 0.3, 2.0], [-x, -0.3, 2.0]])
        order = rng.permutation(2)
        tracks = tracker.update(t, _dets(truth[order] + rng.normal(scale=NOISE_M,
                                                                   size=(2, 3))))
        if k >= 5:
            confirmed = [track for track in tracks if track.confirmed]
            assert len(confirmed) == 2
            for track in confirmed:
                side = int(np.argmin(np.linalg.norm(truth - track.position, axis=1)))
                assert ids_by_side.setdefault(side, track.track_id) == track.track_id
    assert tracker.stats.tracks_created == 2


def test_a_track_survives_a_dropped_scan_and_fills_its_history():
    tracker = Tracker()
    for k in range(10):
        if k == 5:
            continue  # the scan of k = 5 is lost
        tracks = tracker.update(k * TS, _dets([[k * 0.2, 0.0, 1.0]]))
        if k == 6:
            assert len(tracks) == 1 and tracks[0].status is TrackStatus.CONFIRMED
    track = tracker.tracks[0]
    assert track.track_id == 1 and track.positions.shape == (10, 3)
    np.testing.assert_allclose(np.diff(track.times_s), TS)
    np.testing.assert_allclose(track.raw_positions[5], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(track.velocity, [1.0, 0.0, 0.0], atol=1e-9)


def test_lifecycle_tentative_confirmed_coasting_deleted_and_ids_never_reused():
    config = TrackerConfig(confirm_hits=3, delete_after_s=0.5)
    tracker = Tracker(config)
    statuses = [tracker.update(k * TS, _dets([[0.0, 0.0, 1.0]]))[0].status for k in range(3)]
    assert statuses == [TrackStatus.TENTATIVE] * 2 + [TrackStatus.CONFIRMED]
    far = _dets([[50.0, 0.0, 1.0]])
    tracks = tracker.update(3 * TS, far)
    assert {t.track_id: t.status for t in tracks}[1] is TrackStatus.COASTING
    tracker.update(4 * TS, _dets([[50.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    assert {t.track_id: t.status for t in tracker.tracks}[1] is TrackStatus.CONFIRMED
    for k in range(5, 10):
        tracks = tracker.update(k * TS, far)
    assert [t.track_id for t in tracks] == [2]
    tracks = tracker.update(10 * TS, _dets([[50.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    assert sorted(t.track_id for t in tracks) == [2, 3]  # id 1 is not reused
    lone = Tracker(config)
    lone.update(0.0, _dets([[0.0, 0.0, 1.0]]))
    assert lone.update(TS, _dets([[20.0, 0.0, 1.0]]))[0].track_id == 2  # tentative 1 deleted


def test_bad_input_is_skipped_and_counted():
    tracker = Tracker()
    for k in range(5):
        tracker.update(k * TS, _dets([[k * 0.1, 0.0, 1.0]]))
    before = tracker.tracks[0]
    tracker.update(0.3, _dets([[9.0, 9.0, 9.0]]))  # time going backwards
    tracker.update(float('nan'), _dets([[0.0, 0.0, 1.0]]))
    tracker.update(1.0, _dets([[np.nan, 0.0, 1.0], [0.5, 0.0, np.inf]], [0.5, 0.5]))
    tracker.update(1.2, _dets([[0.6, 0.0, 1.0]], [-1.0]))  # non-positive radius
    tracker.update(1.4, _dets(np.zeros((0, 3))))
    tracker.update(1.6, SimpleNamespace(centres=np.zeros((2, 2)), radii=np.zeros(2)))
    tracker.update(1.8, object())
    after = tracker.tracks[0]
    stats = tracker.stats
    assert (stats.skipped_times, stats.invalid_detections, stats.empty_scans,
            stats.malformed_inputs) == (2, 3, 3, 2)
    assert after.track_id == before.track_id and after.hits == before.hits
    np.testing.assert_array_equal(after.raw_positions, before.raw_positions)


def test_history_is_fixed_length_savgol_smoothed_with_a_robust_radius(rng):
    config = TrackerConfig(history_length=30, savgol_window=11, savgol_polyorder=2)
    tracker = Tracker(config)
    radii = np.full(50, 0.5)
    radii[::9] = 0.1  # partial views
    for k in range(50):
        centre = [np.sin(0.1 * k), 0.0, 1.0] + rng.normal(scale=NOISE_M, size=3)
        track = tracker.update(k * TS, _dets([centre], [radii[k]]))[0]
    assert track.positions.shape == (30, 3) and track.times_s[-1] == pytest.approx(49 * TS)
    expected = savgol_filter(track.raw_positions, 11, 2, axis=0, mode='interp')
    np.testing.assert_allclose(track.positions, expected, atol=1e-12)
    assert track.radius == pytest.approx(0.5)
    assert TrackerConfig().history_length >= KoopmanConfig().window_samples


def test_tracks_the_simulated_three_movers_near_the_truth():
    """The figure-8 mover passes behind the circling one (occluded), so ids may restart."""
    world = World(load_scenario(SCENARIOS / 'paper_three_movers.yaml'), seed=2)
    tracker = Tracker()
    for k in range(40):
        for _ in range(20):
            world.step(None, 0.01)
        scan = world.lidar_scan()
        tracks = tracker.update(scan.stamp_s, detect(scan.points, Pose(scan.position,
                                                                          scan.orientation)))
    truth = world.obstacles_truth()
    confirmed = [track for track in tracks if track.confirmed]
    assert len(confirmed) >= 2 and tracker.stats.tracks_created <= 5
    for track in confirmed:
        # 1 m: the far movers are partly occluded by the near one, so their clusters are slivers.
        assert np.min(np.linalg.norm(truth.centers - track.raw_positions[-1], axis=1)) < 1.0


def test_config_validation():
    with pytest.raises(ValueError, match='gate_m'):
        TrackerConfig(gate_m=0.0)
    with pytest.raises(ValueError, match='unknown'):
        TrackerConfig.from_parameters({'tracking.gate': 1.0})
    assert TrackerConfig.from_parameters({'tracking.confirm_hits': 2}).confirm_hits == 2


def test_two_simulated_obstacles_crossing_close_keep_their_ids():
    """Two spheres pass 1.4 m apart (0.4 m between surfaces) in front of a hovering UAV."""
    from koopman_nav.sim import Scenario

    def mover(start, velocity):
        return {'shape': 'sphere', 'radius': 0.5,
                'motion': {'type': 'linear', 'start': start, 'velocity': velocity}}

    scenario = Scenario.from_dict({
        'name': 'crossing', 'duration_s': 20.0, 'ts': TS,
        'uav': {'start': [0.0, 0.0, 2.0], 'goal': [20.0, 0.0, 2.0], 'radius': 0.3,
                'goal_tolerance_m': 0.3},
        'obstacles': [mover([8.0, -5.0, 2.0], [0.0, 1.0, 0.0]),
                      mover([9.4, 5.0, 2.0], [0.0, -1.0, 0.0])]})
    world = World(scenario, seed=4)
    tracker = Tracker()
    owners = {}
    for k in range(60):  # 12 s: both cross y = 0 at t = 5 s
        for _ in range(20):
            world.step(None, 0.01)
        scan = world.lidar_scan()
        tracks = tracker.update(scan.stamp_s, detect(scan.points, Pose(scan.position,
                                                                          scan.orientation)))
        truth = world.obstacles_truth().centers
        for track in tracks:
            if track.confirmed:
                nearest = int(np.argmin(np.linalg.norm(truth - track.raw_positions[-1], axis=1)))
                owners.setdefault(track.track_id, set()).add(nearest)
    assert tracker.stats.tracks_created == 2
    assert len(owners) == 2 and all(len(obstacles) == 1 for obstacles in owners.values())
    assert {obstacle for obstacles in owners.values() for obstacle in obstacles} == {0, 1}
