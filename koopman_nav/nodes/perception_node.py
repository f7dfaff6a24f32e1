"""
The ``perception_module`` node: LiDAR clouds to obstacle spheres in ``map`` (paper, Sec. V).

Subscribes ``/lidar/points`` (PointCloud2 x y z in the sensor frame, sensor-data QoS) and
``/uav/odom`` (Odometry in ``map``); publishes ``/obstacles/detections`` (PointCloud2 in ``map``,
fields x y z radius, the scan's stamp) for every scan. The pose used is the odometry nearest
in time to the scan, within ``max_pose_age_s``; a scan that arrives before the odometry of its
instant waits for it (up to ``WAITING_SCANS``), a malformed cloud or a missing pose is logged
(throttled) and the scan skipped. The pipeline is :func:`koopman_nav.perception.detect`.

Besides the cycle time, ``/diagnostics`` carries the stages of each cycle (``stage.convert``:
the cloud to numpy, a view of the message's buffer and one copy of the valid returns;
``stage.transform``, ``stage.ransac``, ``stage.clustering``, ``stage.fit``: detect()'s;
``stage.publish``: the detections message) and the node's share of the end-to-end latency
(``share``: from the scan's publication, its DDS source timestamp, to the publication of its
detections, waiting for the odometry included).
"""

from __future__ import annotations

from collections import deque
import time

from koopman_nav import ros_conversions as conv
from koopman_nav.extrinsics import SensorMount
from koopman_nav.nodes import topics
from koopman_nav.nodes.common import (CycleTimes, declare, guarded, PoseBuffer, run, source_ns,
                                      wall_ns, WARN_PERIOD_S)
from koopman_nav.nodes.qos import POSE_QOS, SENSOR_QOS, STATE_QOS
from koopman_nav.perception import detect, PerceptionConfig, Pose, STAGES
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

WAITING_SCANS = 5  # [-] scans kept while their odometry is on its way (1 s at 5 Hz)
NODE_PARAMETERS = {  # name: (default, description)
    'max_pose_age_s': (0.1, '[s] largest |odometry stamp - scan stamp| of the pose used'),
    'lidar_frame': ('lidar', 'clouds in another frame_id are rejected (they are not the '
                    "mounted LiDAR's)"),
    'max_points': (300000, '[-] larger clouds are thinned evenly to this many points'),
}


class PerceptionNode(Node):
    """Detects obstacles in each cloud; the callbacks convert, call detect() and publish."""

    def __init__(self, **kwargs) -> None:
        super().__init__('perception_module', **kwargs)
        p = declare(self, NODE_PARAMETERS, [('perception', PerceptionConfig()),
                                            ('lidar_mount', SensorMount())])
        self.lidar_mount = SensorMount.from_parameters(p)
        self.config = PerceptionConfig.from_parameters(p, 'perception')
        self._max_pose_age_s = float(p['max_pose_age_s'])
        self._lidar_frame = str(p['lidar_frame'])
        self._max_points = int(p['max_points'])
        if self._max_points <= 0:
            raise ValueError(f'max_points: expected a positive number, got {self._max_points}')
        self._poses: PoseBuffer[Pose] = PoseBuffer(self._max_pose_age_s)  # the LiDAR's poses
        self._waiting: deque = deque()  # (scan, source ns) newer than every pose, oldest first
        self._stage_names = {stage: f'stage.{stage}' for stage in STAGES}
        self.detections_pub = self.create_publisher(PointCloud2, topics.DETECTIONS,
                                                    STATE_QOS)
        self.create_subscription(Odometry, topics.UAV_ODOM, guarded(self, self._on_odom),
                                 POSE_QOS)
        self.create_subscription(PointCloud2, topics.LIDAR_POINTS,
                                 guarded(self, self._on_cloud), SENSOR_QOS)
        self.cycle_times = CycleTimes(self)

    def _warn(self, text: str) -> None:
        self.get_logger().warn(text, throttle_duration_sec=WARN_PERIOD_S)

    def _on_odom(self, msg: Odometry) -> None:
        position, _, orientation, stamp_s = conv.odometry_to_arrays(msg)
        try:  # the sensor's pose: the base's composed with the mount (base_link -> lidar)
            self._poses.append((stamp_s, Pose(*self.lidar_mount.sensor_pose(position,
                                                                            orientation))))
        except ValueError as error:
            self._warn(f'dropped /uav/odom: {error}')
            return
        while self._waiting and stamp_s >= conv.stamp_to_seconds(
                self._waiting[0][0].header.stamp):
            self._timed_detect(*self._waiting.popleft(), may_wait=False)

    def _on_cloud(self, msg: PointCloud2, info) -> None:  # two arguments: the message info too
        self._timed_detect(msg, source_ns(info))

    def _timed_detect(self, msg: PointCloud2, source: int | None = None,
                      may_wait: bool = True) -> None:
        """Detect in one scan; a scan processed is one cycle (queued or refused ones are not)."""
        start, cpu = time.perf_counter(), time.thread_time()
        if self._detect(msg, source, may_wait):
            self.cycle_times.add_cycle(time.perf_counter() - start, time.thread_time() - cpu)

    def _detect(self, msg: PointCloud2, source: int | None = None,
                may_wait: bool = True) -> bool:
        """Return True when the scan was processed (False: refused, or queued for its pose)."""
        if msg.header.frame_id != self._lidar_frame:
            self._warn(f'rejected a cloud in frame {msg.header.frame_id!r}: the LiDAR frame is '
                       f'{self._lidar_frame!r}')
            return False
        stamp_s = conv.stamp_to_seconds(msg.header.stamp)
        pose = self._poses.at(stamp_s)
        newest_s = self._poses.last_stamp_s
        if pose is None and may_wait and (newest_s is None or newest_s < stamp_s):
            # The odometry of this instant may still be on its way (it and the scan are
            # published together, and callbacks run in no set order): wait for it.
            if len(self._waiting) == WAITING_SCANS:
                self._warn(f'skipped a scan: {WAITING_SCANS} newer ones arrived before its '
                           'odometry')
                self._waiting.popleft()
            self._waiting.append((msg, source))
            return False
        if pose is None:
            self._warn(f'skipped a scan: no /uav/odom within {self._max_pose_age_s} s of '
                       f'its stamp {stamp_s:.3f} s')
            return False
        record = self.cycle_times.record
        start = time.perf_counter()
        try:
            points = conv.cloud_to_points(msg)
            if len(points) > self._max_points:  # bounded work per scan, whatever arrives
                stride = -(-len(points) // self._max_points)
                self._warn(f'a cloud of {len(points)} points: thinned to every {stride}th '
                           f'(max_points {self._max_points})')
                points = points[::stride]
            record('stage.convert', time.perf_counter() - start)
            found = detect(points, pose, self.config)
        except ValueError as error:
            self._warn(f'skipped a malformed cloud: {error}')
            return False
        for stage, seconds in found.stats.stage_times_s.items():
            record(self._stage_names[stage], seconds)
        start = time.perf_counter()
        values = np.column_stack([found.centres, found.radii])
        self.detections_pub.publish(conv.array_to_cloud(values, conv.DETECTION_FIELDS, 'map',
                                                        stamp_s))
        record('stage.publish', time.perf_counter() - start)
        if source is not None:
            record('share', (wall_ns() - source) * 1e-9)
        return True


def main(args: list[str] | None = None) -> None:
    """Run the perception node until shutdown (the Jazzy idiom: init returns None)."""
    run(PerceptionNode, args)


if __name__ == '__main__':
    main()
