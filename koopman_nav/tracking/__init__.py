"""Obstacle tracking: detections to tracks with ids and smoothed histories; no rclpy."""

from koopman_nav.tracking.config import TrackerConfig
from koopman_nav.tracking.tracker import Track, Tracker, TrackerStats, TrackStatus

__all__ = ['Track', 'Tracker', 'TrackerConfig', 'TrackerStats', 'TrackStatus']
