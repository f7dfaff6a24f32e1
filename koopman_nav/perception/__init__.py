"""LiDAR perception: one scan to obstacle spheres in ``map`` (paper, Section V); no rclpy."""

from koopman_nav.perception.config import CENTRE_ESTIMATORS, PerceptionConfig
from koopman_nav.perception.detect import (detect, Detections, DetectionStats, empty_detections,
                                           FIT_CENTROID, FIT_CIRCLE, FIT_SPHERE, Pose, STAGES)
from koopman_nav.perception.sphere_fit import fit_circle_xy, fit_sphere, SphereFit

__all__ = [
    'CENTRE_ESTIMATORS', 'detect', 'DetectionStats', 'Detections', 'empty_detections',
    'FIT_CENTROID', 'FIT_CIRCLE', 'FIT_SPHERE', 'fit_circle_xy', 'fit_sphere',
    'PerceptionConfig', 'Pose', 'SphereFit', 'STAGES',
]
