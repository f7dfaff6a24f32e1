"""The ``obstacle_tracker`` node: detections to tracked obstacles with histories (paper, Sec. V).

Subscribes ``/obstacles/detections`` (PointCloud2 in ``map``, fields x y z radius); publishes at
``publish_rate_hz`` ``/obstacles/tracks`` (PointCloud2 in ``map``, fields id age_s x y z radius:
one point per buffered, smoothed sample of every confirmed or coasting track, oldest first per
track; age_s is how long before the stamp the sample was taken, so the planner rebuilds the Ts
grid) and ``/obstacles/markers`` (MarkerArray, a sphere and an id label per track). A malformed
cloud is logged (throttled) and skipped. The core is :class:`koopman_nav.tracking.Tracker`.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.common import CycleTimes, declare, run, WARN_PERIOD_S
from koopman_nav.nodes.qos import STATE_QOS
from koopman_nav.perception import Detections
from koopman_nav.tracking import Tracker, TrackerConfig

NODE_PARAMETERS = {  # name: (default, description)
    'publish_rate_hz': (5.0, '[Hz] rate of /obstacles/tracks and /obstacles/markers'),
}


class TrackerNode(Node):
    """Feeds each detection cloud to a Tracker and publishes the tracks on a timer."""

    def __init__(self, **kwargs) -> None:
        super().__init__('obstacle_tracker', **kwargs)
        p = declare(self, NODE_PARAMETERS, [('tracking', TrackerConfig())])
        self.tracker = Tracker(TrackerConfig.from_parameters(p, 'tracking'))
        self._period_s = 1.0 / float(p['publish_rate_hz'])
        self._stamp_s = None
        self.tracks_pub = self.create_publisher(PointCloud2, '/obstacles/tracks', STATE_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, '/obstacles/markers', STATE_QOS)
        self.create_subscription(PointCloud2, '/obstacles/detections', self._on_detections,
                                 STATE_QOS)
        self.create_timer(self._period_s, self._on_timer)
        self.cycle_times = CycleTimes(self)

    def _on_detections(self, msg: PointCloud2) -> None:
        with self.cycle_times.measure():
            self._update(msg)

    def _update(self, msg: PointCloud2) -> None:
        try:
            values = conv.cloud_to_array(msg, conv.DETECTION_FIELDS).astype(np.float64)
        except ValueError as error:
            self.get_logger().warn(f'skipped malformed detections: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)
            return
        stamp_s = conv.stamp_to_seconds(msg.header.stamp)
        skipped = self.tracker.stats.skipped_times
        self.tracker.update(stamp_s, Detections(values[:, :3], values[:, 3]))
        if self.tracker.stats.skipped_times > skipped:
            self.get_logger().warn(f'skipped detections stamped {stamp_s:.3f} s: not after the '
                                   'previous ones', throttle_duration_sec=WARN_PERIOD_S)
        else:
            self._stamp_s = stamp_s

    def _on_timer(self) -> None:
        if self._stamp_s is None:
            return
        tracks = [track for track in self.tracker.tracks if track.confirmed]
        rows = [np.column_stack([np.full(len(t.times_s), t.track_id), self._stamp_s - t.times_s,
                                 t.positions, np.full(len(t.times_s), t.radius)])
                for t in tracks]
        values = np.vstack(rows) if rows else np.zeros((0, len(conv.TRACK_FIELDS)))
        self.tracks_pub.publish(conv.array_to_cloud(values, conv.TRACK_FIELDS, 'map',
                                                    self._stamp_s))
        self.markers_pub.publish(conv.tracks_to_markers(
            [t.track_id for t in tracks], [t.position for t in tracks],
            [t.radius for t in tracks], 'map', self._stamp_s, 2.0 * self._period_s))


def main(args: list[str] | None = None) -> None:
    """Run the tracker node until shutdown (the Jazzy idiom: init returns None)."""
    run(TrackerNode, args)


if __name__ == '__main__':
    main()
