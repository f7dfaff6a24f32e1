"""
The ``obstacle_tracker`` node: detections to tracked obstacles with histories (paper, Sec. V).

Subscribes ``obstacles/detections`` (PointCloud2 in ``map``, x y z radius) and ``uav/odom``;
publishes ``obstacles/tracks`` (PointCloud2 in ``map``, id age_s x y z radius: one row per
buffered smoothed sample of every confirmed or coasting track, oldest first per track, age_s
before the stamp; :func:`koopman_nav.tracking.tracker.tracks_to_rows`) and ``obstacles/markers``
(only while someone subscribes). Each cloud is fed to :class:`koopman_nav.tracking.Tracker`
with the LiDAR pose nearest its stamp (within ``max_pose_age_s``; without one every miss
counts). The tracks go out as soon as a cloud is fed (``publish_on_detections``), the
``publish_rate_hz`` timer republishing only when none went out for WATCHDOG_PERIODS periods.

Bad input never drops a real scan: a second cloud with the last one's stamp is merged into
that update, one stamped more than ``max_future_s`` ahead is rejected, an older one skipped;
after ``detections_timeout_s`` without detections no tracks are published (koopman_mpc sees
them go stale and holds). Why these choices: docs/design/nodes.md, "obstacle_tracker".
``/diagnostics`` carries the stages (``stage.convert``, ``stage.track``, ``stage.publish``) and
``share``, from the detections' publication to that of the tracks updated with them.
"""

from __future__ import annotations

import copy
import time

from koopman_nav import ros_conversions as conv
from koopman_nav.extrinsics import SensorMount
from koopman_nav.nodes import topics
from koopman_nav.nodes.common import (CycleTimes, declare, guarded, PoseBuffer, run, source_ns,
                                      wall_ns, WARN_PERIOD_S)
from koopman_nav.nodes.qos import POSE_QOS, STATE_QOS
from koopman_nav.perception import Detections
from koopman_nav.tracking import Tracker, TrackerConfig
from koopman_nav.tracking.tracker import tracks_to_rows
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

NODE_PARAMETERS = {  # name: (default, description)
    'publish_rate_hz': (5.0, '[Hz] rate of /obstacles/tracks and /obstacles/markers'),
    'max_pose_age_s': (0.1, '[s] largest |odometry stamp - detections stamp| of the pose used'),
    'max_future_s': (0.5, '[s] detections stamped further ahead of the clock are rejected'),
    'detections_timeout_s': (1.0, '[s] no detections this long: tracks are withheld (stale)'),
    'publish_on_detections': (True, 'publish the tracks as soon as detections are fed (the '
                              'timer then only republishes when none went out)'),
}
WATCHDOG_PERIODS = 1.5  # [periods] the timer republishes when no tracks went out this long


class TrackerNode(Node):
    """Feeds each detection cloud to a Tracker and publishes the tracks on a timer."""

    def __init__(self, **kwargs) -> None:
        super().__init__('obstacle_tracker', **kwargs)
        p = declare(self, NODE_PARAMETERS, [('tracking', TrackerConfig()),
                                            ('lidar_mount', SensorMount())])
        self.lidar_mount = SensorMount.from_parameters(p)
        self.tracker = Tracker(TrackerConfig.from_parameters(p, 'tracking'))
        self._period_s = 1.0 / float(p['publish_rate_hz'])
        self._stamp_s = None
        self._on_detections_publish = bool(p['publish_on_detections'])
        self._published_s = None  # node-clock time of the newest tracks publication
        self._source = None  # DDS source timestamp [ns] of the detections at _stamp_s
        self._shared_stamp_s = None  # the newest stamp whose share was recorded
        self._max_pose_age_s = float(p['max_pose_age_s'])
        self._max_future_s = float(p['max_future_s'])
        self._detections_timeout_s = float(p['detections_timeout_s'])
        self._last_detections = None  # (stamp_s, values, the tracker before that update)
        self._detections_received_s = None  # node-clock time of the newest detections
        # The sensor's (position, orientation) at each odometry stamp.
        self._poses: PoseBuffer[tuple[np.ndarray, np.ndarray]] = PoseBuffer(
            self._max_pose_age_s)
        self.tracks_pub = self.create_publisher(PointCloud2, topics.TRACKS, STATE_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, topics.TRACK_MARKERS, STATE_QOS)
        self.create_subscription(PointCloud2, topics.DETECTIONS,
                                 guarded(self, self._on_detections),
                                 STATE_QOS)
        self.create_subscription(Odometry, topics.UAV_ODOM, guarded(self, self._on_odom),
                                 POSE_QOS)
        self.create_timer(self._period_s, guarded(self, self._on_timer))
        self.cycle_times = CycleTimes(self)

    def _on_odom(self, msg: Odometry) -> None:
        position, _, orientation, stamp_s = conv.odometry_to_arrays(msg)
        try:  # the visibility checks need the sensor's pose: the base's with the mount
            self._poses.append((stamp_s, self.lidar_mount.sensor_pose(position, orientation)))
        except ValueError:
            self.get_logger().warn('dropped odometry with a degenerate orientation',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _pose_at(self, stamp_s: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """
        Return the buffered (position, orientation) nearest to ``stamp_s``.

        (None, None) if none is within max_pose_age_s: the tracker then checks no visibility.
        """
        pose = self._poses.at(stamp_s)
        return (None, None) if pose is None else pose

    def _on_detections(self, msg: PointCloud2, info) -> None:  # two arguments: the info too
        with self.cycle_times.measure():
            if self._update(msg, source_ns(info)) and self._on_detections_publish:
                self._publish()

    def _update(self, msg: PointCloud2, source: int | None = None) -> bool:
        """Feed one detection cloud; whether it was fed."""
        start = time.perf_counter()
        try:
            values = conv.cloud_to_array(msg, conv.DETECTION_FIELDS, np.float64)
        except ValueError as error:
            self.get_logger().warn(f'skipped malformed detections: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)
            return False
        self.cycle_times.record('stage.convert', time.perf_counter() - start)
        start = time.perf_counter()
        stamp_s = conv.stamp_to_seconds(msg.header.stamp)
        now_s = self._now_s()
        if stamp_s > now_s + self._max_future_s:
            self.get_logger().warn(f'rejected detections stamped {stamp_s - now_s:.2f} s in the '
                                   f'future (> max_future_s {self._max_future_s} s)',
                                   throttle_duration_sec=WARN_PERIOD_S)
            return False
        if self._last_detections is not None and stamp_s == self._last_detections[0]:
            # Two clouds of one instant: redo that update with both (never drop either).
            _, previous, before = self._last_detections
            values = np.vstack([previous, values])
            self.tracker = copy.deepcopy(before)
            self.get_logger().warn(f'two detection clouds stamped {stamp_s:.3f} s: merged',
                                   throttle_duration_sec=WARN_PERIOD_S)
        before = copy.deepcopy(self.tracker)
        skipped = self.tracker.stats.skipped_times
        position, orientation = self._pose_at(stamp_s)
        self.tracker.update(stamp_s, Detections(values[:, :3], values[:, 3]), position,
                            orientation)
        if self.tracker.stats.skipped_times > skipped:
            self.get_logger().warn(f'skipped detections stamped {stamp_s:.3f} s: not after the '
                                   'previous ones', throttle_duration_sec=WARN_PERIOD_S)
            return False
        self._stamp_s = stamp_s
        self._source = source
        self._last_detections = (stamp_s, values, before)
        self._detections_received_s = now_s
        self.cycle_times.record('stage.track', time.perf_counter() - start)
        return True

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_timer(self) -> None:
        if self._stamp_s is None:
            return
        silent_s = self._now_s() - self._detections_received_s
        if silent_s > self._detections_timeout_s:
            self.get_logger().warn(f'no detections for {silent_s:.1f} s (perception silent?): '
                                   f'tracks withheld', throttle_duration_sec=WARN_PERIOD_S)
            return
        if (self._on_detections_publish and self._published_s is not None
                and self._now_s() - self._published_s < WATCHDOG_PERIODS * self._period_s):
            return
        self._publish()

    def _publish(self) -> None:
        """Publish the confirmed tracks as of the newest detections (and markers if wanted)."""
        start = time.perf_counter()
        tracks = [track for track in self.tracker.tracks if track.confirmed]
        self.tracks_pub.publish(conv.array_to_cloud(tracks_to_rows(tracks, self._stamp_s),
                                                    conv.TRACK_FIELDS, 'map', self._stamp_s))
        self._published_s = self._now_s()
        if self.markers_pub.get_subscription_count() > 0:  # RViz (or a recorder) listens
            self.markers_pub.publish(conv.tracks_to_markers(
                [t.track_id for t in tracks], [t.position for t in tracks],
                [t.radius for t in tracks], 'map', self._stamp_s, 2.0 * self._period_s))
        self.cycle_times.record('stage.publish', time.perf_counter() - start)
        if self._source is not None and self._shared_stamp_s != self._stamp_s:
            self._shared_stamp_s = self._stamp_s
            self.cycle_times.record('share', (wall_ns() - self._source) * 1e-9)


def main(args: list[str] | None = None) -> None:
    """Run the tracker node until shutdown (the Jazzy idiom: init returns None)."""
    run(TrackerNode, args)


if __name__ == '__main__':
    main()
