"""Tracker: ids kept through close passes and dropped scans, lifecycle, bad input counted."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

from koopman_nav.perception import detect, Pose
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.sim import load_scenario, World
from koopman_nav.tracking import Tracker, TrackerConfig, TrackStatus
import numpy as np
import pytest
from scipy.signal import savgol_filter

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
    # Without re-identification: with it, the obstacle seen again at 0, 0, 1 would resume id 1
    # (test_tracker_reid.py); what this checks is that a new track never reuses an id.
    config = TrackerConfig(confirm_hits=3, delete_after_s=0.5, reid_window_s=0.0)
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
        pose = Pose(scan.position, scan.orientation)
        tracks = tracker.update(scan.stamp_s, detect(scan.points, pose))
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
        pose = Pose(scan.position, scan.orientation)
        tracks = tracker.update(scan.stamp_s, detect(scan.points, pose))
        truth = world.obstacles_truth().centers
        for track in tracks:
            if track.confirmed:
                nearest = int(np.argmin(np.linalg.norm(truth - track.raw_positions[-1], axis=1)))
                owners.setdefault(track.track_id, set()).add(nearest)
    assert tracker.stats.tracks_created == 2
    assert len(owners) == 2 and all(len(obstacles) == 1 for obstacles in owners.values())
    assert {obstacle for obstacles in owners.values() for obstacle in obstacles} == {0, 1}


def _pass_overhead(sensor_position, hidden_scans, config=None):
    """
    Track a sphere that is hidden for ``hidden_scans`` scans and seen again.

    The sphere (radius 0.5 m) drifts along x at 2 m height: seen for 10 scans at x = -6..-4 m,
    then not detected for ``hidden_scans`` scans (every other one empty, the others with one new
    detection far away), then seen again further on. Returns the tracker and the first track id
    of each scan (None when there is no track near the sphere).
    """
    tracker = Tracker(config)
    history = []
    for k in range(10 + hidden_scans + 3):
        centre = [-6.0 + 0.2 * k, 0.0, 2.0]
        if k < 10 or k >= 10 + hidden_scans:
            scan = [centre]
        else:
            scan = np.zeros((0, 3)) if k % 2 else [[10.0 + k, -10.0, 0.0]]
        tracks = tracker.update(k * TS, _dets(scan), sensor_position)
        near = [t for t in tracks if np.linalg.norm(t.position - centre) < 3.0]
        history.append(near[0] if near else None)
    return tracker, history


def test_a_track_out_of_the_vertical_fov_coasts_longer_and_keeps_its_id():
    """Overhead at 2 m the sphere's nearest part is 20+ deg up: out of the +-15 deg beams."""
    from koopman_nav.tracking import out_of_view

    config = TrackerConfig()
    hidden_scans = int(round(0.5 * (config.delete_after_s + config.unseen_delete_after_s)
                             / TS))  # between the two deletion times
    assert hidden_scans * TS > config.delete_after_s
    sensor = np.array([-2.0, 0.0, 0.0])
    midway = [-6.0 + 0.2 * (10 + hidden_scans // 2), 0.0, 2.0]
    assert out_of_view([midway], [0.5], sensor, (0.0, 0.0, 0.0, 1.0),
                       config.sensor_vertical_fov_deg, config.sensor_min_range_m,
                       config.sensor_max_range_m)[0]
    tracker, history = _pass_overhead(sensor, hidden_scans, config)
    for track in history[10:10 + hidden_scans]:  # coasting, still published
        assert track.track_id == 1 and track.status is TrackStatus.COASTING
    final = history[-1]
    assert final.track_id == 1 and final.status is TrackStatus.CONFIRMED
    assert tracker.stats.hidden_misses == hidden_scans
    assert final.positions.shape[0] == len(history)  # the gap interpolated
    np.testing.assert_allclose(np.diff(final.raw_positions[:, 0]), 0.2, atol=1e-9)
    # Hidden for longer than unseen_delete_after_s: deleted after all, a new id when seen
    # (without re-identification; with it, the id is resumed: test_tracker_reid.py).
    long_scans = int(round(config.unseen_delete_after_s / TS)) + 2
    _, history = _pass_overhead(sensor, long_scans, replace(config, reid_window_s=0.0))
    assert history[10 + long_scans - 1] is None and history[-1].track_id > 1
    _, history = _pass_overhead(sensor, long_scans, config)
    assert history[10 + long_scans - 1] is None and history[-1].track_id == 1


def test_a_track_in_view_but_undetected_is_deleted_after_delete_after_s():
    """The same pass seen from 15 m behind, level with the sphere: in view all along."""
    config = TrackerConfig()
    hidden_scans = int(round(0.5 * (config.delete_after_s + config.unseen_delete_after_s)
                             / TS))
    sensor = np.array([-20.0, 0.0, 2.0])
    config = replace(config, reid_window_s=0.0)  # with it, seen again it resumes id 1
    tracker, history = _pass_overhead(sensor, hidden_scans, config)
    deleted_at = next(k for k, track in enumerate(history) if k >= 10 and track is None)
    # last seen at scan 9; deleted delete_after_s later (to a scan), as without a pose
    assert abs((deleted_at - 9) * TS - config.delete_after_s) <= TS
    _, blind = _pass_overhead(None, hidden_scans, config)
    assert deleted_at == next(k for k, track in enumerate(blind) if k >= 10 and track is None)
    assert tracker.stats.hidden_misses == 0 and history[-1].track_id > 1
    # Beyond the range it is hidden: it coasts on.
    tracker, history = _pass_overhead(sensor - [20.0, 0.0, 0.0], hidden_scans, config)
    assert all(track.track_id == 1 for track in history)


def test_without_a_sensor_pose_nothing_changes():
    config = TrackerConfig()
    hidden_scans = int(round(0.5 * (config.delete_after_s + config.unseen_delete_after_s)
                             / TS))
    sensor = np.array([-2.0, 0.0, 0.0])
    short = TrackerConfig(delete_after_s=config.delete_after_s,
                          unseen_delete_after_s=config.delete_after_s)

    def ids(history):
        return [None if track is None else track.track_id for track in history]

    with_pose = ids(_pass_overhead(sensor, hidden_scans, config)[1])
    without = ids(_pass_overhead(None, hidden_scans, config)[1])
    assert without == ids(_pass_overhead(sensor, hidden_scans, short)[1])  # the old rule
    assert None in without and None not in with_pose
    tracker = Tracker(config)
    tracker.update(0.0, _dets([[0.0, 0.0, 1.0]]), [np.nan, 0.0, 0.0])
    tracker.update(TS, _dets([[0.0, 0.0, 1.0]]), [0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    assert tracker.stats.invalid_poses == 2 and tracker.stats.updates == 2


def test_out_of_view_accounts_for_the_radius_the_range_and_the_attitude():
    from koopman_nav.tracking import out_of_view

    fov, near, far = (-15.0, 15.0), 0.5, 20.0
    level = (0.0, 0.0, 0.0, 1.0)
    # 20 deg up: hidden as a point, seen with a radius that reaches below 15 deg.
    centre = [[np.cos(np.radians(20.0)) * 5.0, 0.0, np.sin(np.radians(20.0)) * 5.0]]
    assert out_of_view(centre, [0.1], np.zeros(3), level, fov, near, far)[0]
    assert not out_of_view(centre, [1.0], np.zeros(3), level, fov, near, far)[0]
    # Pitched 10 deg nose up (about -y), the sensor's beams reach 25 deg: seen.
    half = np.radians(10.0) / 2.0
    nose_up = (0.0, -np.sin(half), 0.0, np.cos(half))
    assert not out_of_view(centre, [0.1], np.zeros(3), nose_up, fov, near, far)[0]
    # Range: the near side within 20 m is seen; inside the self filter is not; a sphere that
    # holds the sensor is (a collision, never hidden).
    assert not out_of_view([[20.4, 0.0, 0.0]], [0.5], np.zeros(3), level, fov, near, far)[0]
    assert out_of_view([[20.6, 0.0, 0.0]], [0.5], np.zeros(3), level, fov, near, far)[0]
    assert out_of_view([[0.2, 0.0, 0.0]], [0.1], np.zeros(3), level, fov, near, far)[0]
    assert not out_of_view([[0.0, 0.0, 0.3]], [0.5], np.zeros(3), level, fov, near, far)[0]


def test_visibility_config_validation():
    with pytest.raises(ValueError, match='unseen_delete_after_s'):
        TrackerConfig(delete_after_s=2.0, unseen_delete_after_s=1.0)
    with pytest.raises(ValueError, match='sensor_vertical_fov_deg'):
        TrackerConfig(sensor_vertical_fov_deg=(15.0, -15.0))
    with pytest.raises(ValueError, match='sensor_min_range_m'):
        TrackerConfig(sensor_min_range_m=30.0)
    assert TrackerConfig(sensor_vertical_fov_deg=[-10, 10]).sensor_vertical_fov_deg == (
        -10.0, 10.0)


def test_a_hidden_track_grows_its_radius_until_seen_again():
    growth = 0.5  # [m/s]
    config = TrackerConfig(hidden_radius_growth_m_s=growth)
    hidden_scans = 10
    _, history = _pass_overhead(np.array([-2.0, 0.0, 0.0]), hidden_scans, config)
    radii = [track.radius for track in history[10:10 + hidden_scans]]
    np.testing.assert_allclose(radii, 0.5 + growth * TS * np.arange(1, hidden_scans + 1))
    assert history[-1].radius == pytest.approx(0.5)
    _, blind = _pass_overhead(None, hidden_scans, config)  # no pose: never hidden
    assert all(track.radius == pytest.approx(0.5) for track in blind if track is not None)


def test_a_sphere_behind_a_nearer_detection_is_occluded_and_one_beside_it_is_not():
    from koopman_nav.tracking.visibility import occluded

    sensor = np.zeros(3)
    nearer = np.array([[5.0, 0.0, 0.0]]), np.array([0.5])
    spheres = np.array([[10.0, 0.0, 0.0],    # straight behind: occluded
                        [10.0, 0.8, 0.0],    # behind, discs overlapping: occluded
                        [10.0, 5.0, 0.0],    # far to the side: visible
                        [3.0, 0.0, 0.0]])    # in front of the detection: visible
    result = occluded(spheres, np.full(4, 0.5), sensor, *nearer)
    assert result.tolist() == [True, True, False, False]
    assert occluded(spheres, np.full(4, 0.5), sensor, np.zeros((0, 3)), np.zeros(0)).tolist() \
        == [False] * 4


@pytest.mark.parametrize('occlusion_hides', [True, False])
def test_a_track_shadowed_by_a_nearer_obstacle_coasts_only_with_occlusion(occlusion_hides):
    """
    Check that a track shadowed by a nearer obstacle coasts only with occlusion_hides.

    A still sphere 10 m ahead is seen, then a nearer one (5 m) moves in front of it and only the
    nearer one is detected: behind it, the far track is hidden, not missed.
    """
    config = TrackerConfig(occlusion_hides=occlusion_hides)
    tracker = Tracker(config)
    sensor = np.array([0.0, 0.0, 2.0])
    far, near = [10.0, 0.0, 2.0], [5.0, 0.0, 2.0]
    for k in range(5):
        tracker.update(k * TS, _dets([far, [5.0, 3.0, 2.0]]), sensor)
    far_id = next(t.track_id for t in tracker.tracks if abs(t.position[0] - 10.0) < 0.5)
    shadowed_s = 0.5 * (config.delete_after_s + config.unseen_delete_after_s)
    steps = int(round(shadowed_s / TS))
    for k in range(5, 5 + steps):
        tracker.update(k * TS, _dets([near]), sensor)
    kept = any(t.track_id == far_id for t in tracker.tracks)
    assert kept == occlusion_hides
