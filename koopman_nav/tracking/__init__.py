"""Obstacle tracking: detections to tracks with ids and smoothed histories; no rclpy."""

from koopman_nav.tracking.config import TrackerConfig
from koopman_nav.tracking.tracker import (
    Track, Tracker, TrackerStats, TrackStatus, tracks_from_rows)

__all__ = ['Track', 'Tracker', 'TrackerConfig', 'TrackerStats', 'TrackStatus',
           'tracks_from_rows']
