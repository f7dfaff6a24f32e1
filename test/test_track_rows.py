"""The rows of /obstacles/tracks: tracks -> rows -> tracks gives the tracks back."""

from koopman_nav.perception import Detections
from koopman_nav.tracking import Tracker, TrackerConfig, tracks_from_rows
from koopman_nav.tracking.tracker import tracks_to_rows
import numpy as np


def _tracked(scans=12, ts=0.2):
    """Two obstacles, one moving, one still, tracked over ``scans`` scans."""
    tracker = Tracker(TrackerConfig())
    for k in range(scans):
        centres = np.array([[5.0 + 0.3 * k, 1.0, 2.0], [8.0, -2.0, 1.5]])
        tracker.update(k * ts, Detections(centres, np.array([0.5, 0.3])))
    return [t for t in tracker.tracks if t.confirmed], (scans - 1) * ts


def test_tracks_to_rows_and_back_keeps_every_sample():
    tracks, stamp_s = _tracked()
    assert len(tracks) == 2
    rows = tracks_to_rows(tracks, stamp_s)
    assert rows.shape == (sum(len(t.times_s) for t in tracks), 6)
    back = tracks_from_rows(rows, stamp_s)
    assert [t.track_id for t in back] == [t.track_id for t in tracks]
    for original, rebuilt in zip(tracks, back):
        np.testing.assert_allclose(rebuilt.times_s, original.times_s, atol=1e-12)
        np.testing.assert_allclose(rebuilt.positions, original.positions)
        np.testing.assert_allclose(rebuilt.position, original.positions[-1])
        assert rebuilt.radius == original.radius
    np.testing.assert_allclose(tracks_to_rows(back, stamp_s), rows, atol=1e-12)


def test_rows_hold_id_age_and_samples_oldest_first():
    tracks, stamp_s = _tracked()
    rows = tracks_to_rows(tracks, stamp_s)
    first = rows[rows[:, 0] == tracks[0].track_id]
    np.testing.assert_allclose(first[:, 1], stamp_s - tracks[0].times_s)
    assert np.all(np.diff(first[:, 1]) < 0)  # ages fall: oldest sample first
    np.testing.assert_allclose(first[:, 2:5], tracks[0].positions)
    assert np.all(first[:, 5] == tracks[0].radius)


def test_no_track_gives_no_row():
    assert tracks_to_rows([], 3.0).shape == (0, 6)
    assert tracks_from_rows(tracks_to_rows([], 3.0), 3.0) == []
