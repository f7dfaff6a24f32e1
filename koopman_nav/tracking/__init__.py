"""Obstacle tracking: detections to tracks with ids and smoothed histories; no rclpy."""

from koopman_nav.tracking.config import TrackerConfig
from koopman_nav.tracking.tracker import (Track, Tracker, TrackerStats, tracks_from_rows,
                                          TrackStatus)
from koopman_nav.tracking.visibility import out_of_view

__all__ = ['out_of_view', 'Track', 'Tracker', 'TrackerConfig', 'TrackerStats', 'TrackStatus',
           'tracks_from_rows']
