"""
The one place that converts ROS 2 messages to numpy arrays and back.

It imports message classes but not rclpy, so it is unit-tested without ``rclpy.init``. One
module per kind of message: :mod:`.stamps`, :mod:`.clouds` (PointCloud2), :mod:`.odometry`
(Odometry, TransformStamped, Twist), :mod:`.mission` (the mission status), :mod:`.diagnostics`
(cycle times) and :mod:`.markers` (Path and MarkerArray for RViz). Every public name is also
here, so ``from koopman_nav import ros_conversions as conv`` reaches ``conv.<name>``.
"""

from koopman_nav.ros_conversions.clouds import (array_to_cloud, cloud_field_views, cloud_to_array,
                                                cloud_to_points, DETECTION_FIELDS, FLOAT32_BYTES,
                                                OBSTACLE_FIELDS, POINT_FIELD_NAMES,
                                                POINT_FIELD_TYPES, points_to_cloud, TRACK_FIELDS,
                                                valid_points_mask, XYZ)
from koopman_nav.ros_conversions.diagnostics import (cycle_diagnostics, CYCLE_KEYS, CYCLE_SUFFIX,
                                                     cycle_times_from_diagnostics, MS_PER_S,
                                                     series_from_diagnostics, SERIES_KEYS,
                                                     SERIES_PERCENTILES)
from koopman_nav.ros_conversions.markers import (control_output_to_markers, LABEL_HEIGHT_M,
                                                 MARKER_ALPHA, plan_to_markers, PLANE_SIZE_M,
                                                 PLANE_THICKNESS_M, positions_to_path,
                                                 PREDICTION_LINE_WIDTH_M,
                                                 PREDICTION_RADIUS_NAMESPACE,
                                                 PREDICTIONS_NAMESPACE, tracks_to_markers)
from koopman_nav.ros_conversions.mission import mission_from_msg, mission_to_msg
from koopman_nav.ros_conversions.odometry import (odometry_from_state, odometry_to_arrays,
                                                  transform_from_pose, twist_to_velocity,
                                                  velocity_to_twist)
from koopman_nav.ros_conversions.stamps import (NANOSECONDS_PER_SECOND, seconds_to_stamp,
                                                stamp_to_seconds)

__all__ = [
    'array_to_cloud', 'cloud_field_views', 'cloud_to_array', 'cloud_to_points',
    'control_output_to_markers', 'cycle_diagnostics', 'CYCLE_KEYS', 'CYCLE_SUFFIX',
    'cycle_times_from_diagnostics', 'DETECTION_FIELDS', 'FLOAT32_BYTES', 'LABEL_HEIGHT_M',
    'MARKER_ALPHA', 'mission_from_msg', 'mission_to_msg', 'MS_PER_S', 'NANOSECONDS_PER_SECOND',
    'OBSTACLE_FIELDS', 'odometry_from_state', 'odometry_to_arrays', 'plan_to_markers',
    'PLANE_SIZE_M', 'PLANE_THICKNESS_M', 'POINT_FIELD_NAMES', 'POINT_FIELD_TYPES',
    'points_to_cloud', 'positions_to_path', 'PREDICTION_LINE_WIDTH_M',
    'PREDICTION_RADIUS_NAMESPACE', 'PREDICTIONS_NAMESPACE', 'seconds_to_stamp',
    'series_from_diagnostics', 'SERIES_KEYS', 'SERIES_PERCENTILES', 'stamp_to_seconds',
    'TRACK_FIELDS', 'tracks_to_markers', 'transform_from_pose', 'twist_to_velocity',
    'valid_points_mask', 'velocity_to_twist', 'XYZ',
]
