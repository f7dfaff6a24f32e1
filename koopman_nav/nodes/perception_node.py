"""The ``perception_module`` node: LiDAR clouds to obstacle spheres in ``map`` (paper, Sec. V).

Subscribes ``/lidar/points`` (PointCloud2 x y z in the sensor frame, sensor-data QoS) and
``/uav/odom`` (Odometry in ``map``); publishes ``/obstacles/detections`` (PointCloud2 in ``map``,
fields x y z radius, the scan's stamp) for every scan. The pose used is the odometry nearest
in time to the scan, within ``max_pose_age_s``; a malformed cloud or a missing pose is logged
(throttled) and the scan skipped. The pipeline is :func:`koopman_nav.perception.detect`.
"""

from __future__ import annotations

from collections import deque

from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.common import declare, run, WARN_PERIOD_S
from koopman_nav.nodes.qos import SENSOR_QOS, STATE_QOS
from koopman_nav.perception import detect, PerceptionConfig, Pose

POSE_BUFFER = 200  # [-] odometry messages kept to look up the pose at a scan's stamp
NODE_PARAMETERS = {  # name: (default, description)
    'max_pose_age_s': (0.1, '[s] largest |odometry stamp - scan stamp| of the pose used'),
}


class PerceptionNode(Node):
    """Detects obstacles in each cloud; the callbacks convert, call detect() and publish."""

    def __init__(self, **kwargs) -> None:
        super().__init__('perception_module', **kwargs)
        p = declare(self, NODE_PARAMETERS, [('perception', PerceptionConfig())])
        self.config = PerceptionConfig.from_parameters(p, 'perception')
        self._max_pose_age_s = float(p['max_pose_age_s'])
        self._poses: deque = deque(maxlen=POSE_BUFFER)  # (stamp_s, Pose)
        self.detections_pub = self.create_publisher(PointCloud2, '/obstacles/detections',
                                                    STATE_QOS)
        self.create_subscription(Odometry, '/uav/odom', self._on_odom, STATE_QOS)
        self.create_subscription(PointCloud2, '/lidar/points', self._on_cloud, SENSOR_QOS)

    def _warn(self, text: str) -> None:
        self.get_logger().warn(text, throttle_duration_sec=WARN_PERIOD_S)

    def _on_odom(self, msg: Odometry) -> None:
        position, _, orientation, stamp_s = conv.odometry_to_arrays(msg)
        try:
            self._poses.append((stamp_s, Pose(position, orientation)))
        except ValueError as error:
            self._warn(f'dropped /uav/odom: {error}')

    def _on_cloud(self, msg: PointCloud2) -> None:
        stamp_s = conv.stamp_to_seconds(msg.header.stamp)
        pose = self._pose_at(stamp_s)
        if pose is None:
            self._warn(f'skipped a scan: no /uav/odom within {self._max_pose_age_s} s of '
                       f'its stamp {stamp_s:.3f} s')
            return
        try:
            found = detect(conv.cloud_to_array(msg), pose, self.config)
        except ValueError as error:
            self._warn(f'skipped a malformed cloud: {error}')
            return
        values = np.column_stack([found.centres, found.radii])
        self.detections_pub.publish(conv.array_to_cloud(values, conv.DETECTION_FIELDS, 'map',
                                                        stamp_s))

    def _pose_at(self, stamp_s: float) -> Pose | None:
        """The buffered pose nearest to ``stamp_s``, or None if none is close enough."""
        if not self._poses:
            return None
        stamp, pose = min(self._poses, key=lambda item: abs(item[0] - stamp_s))
        return pose if abs(stamp - stamp_s) <= self._max_pose_age_s else None


def main(args: list[str] | None = None) -> None:
    """Run the perception node until shutdown (the Jazzy idiom: init returns None)."""
    run(PerceptionNode, args)
