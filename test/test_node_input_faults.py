"""
Bad input at the nodes (issue 12, item 8).

The real scan is never dropped, stale inputs stop being trusted, a planner exception becomes a
hold, a foreign or huge cloud is refused or bounded. The nodes' callbacks are called directly,
so every case is deterministic.
"""

from koopman_nav import ros_conversions as conv
import numpy as np
import pytest
from rclpy.parameter import Parameter

pytestmark = pytest.mark.graph


class Published:
    """Replaces a publisher: keeps what the node publishes."""

    def __init__(self):
        self.messages = []

    def publish(self, msg):
        self.messages.append(msg)

    def get_subscription_count(self):
        return 1


def _detections(centres, stamp_s, radius=0.5):
    values = np.column_stack([np.asarray(centres, dtype=float),
                              np.full(len(centres), radius)])
    return conv.array_to_cloud(values, conv.DETECTION_FIELDS, 'map', stamp_s)


def _tracked_ids(tracker_node):
    published = tracker_node.tracks_pub.messages
    if not published:
        return set()
    rows = conv.cloud_to_array(published[-1], conv.TRACK_FIELDS)
    return {int(i) for i in rows[:, 0]}


def test_two_clouds_with_one_stamp_are_merged_not_dropped(context):
    from koopman_nav.nodes.tracker_node import TrackerNode

    node = TrackerNode(context=context)
    node.tracks_pub, node.markers_pub = Published(), Published()
    try:
        now = node.get_clock().now().nanoseconds * 1e-9
        a, b = [[5.0, 0.0, 2.0]], [[0.0, 6.0, 2.0]]
        for k in range(5):  # the real scan, then an injected one with the same stamp
            stamp = now - 1.0 + 0.2 * k
            node._update(_detections(a, stamp))
            node._update(_detections(b, stamp))
        node._on_timer()
    finally:
        node.destroy_node()
    positions = {tuple(np.round(t.position, 1)) for t in node.tracker.tracks if t.confirmed}
    assert (5.0, 0.0, 2.0) in positions and (0.0, 6.0, 2.0) in positions
    assert len(_tracked_ids(node)) == 2


def test_detections_from_the_future_are_rejected_and_do_not_block_real_ones(context):
    from koopman_nav.nodes.tracker_node import TrackerNode

    node = TrackerNode(context=context)
    node.tracks_pub, node.markers_pub = Published(), Published()
    try:
        now = node.get_clock().now().nanoseconds * 1e-9
        node._update(_detections([[9.0, 9.0, 2.0]], now + 100.0))  # a forged stamp
        for k in range(4):
            node._update(_detections([[5.0, 0.0, 2.0]], now - 1.0 + 0.2 * k))
        node._on_timer()
    finally:
        node.destroy_node()
    assert node.tracker.stats.updates == 4
    assert [tuple(np.round(t.position, 1)) for t in node.tracker.tracks] == [(5.0, 0.0, 2.0)]


def test_without_detections_the_tracks_go_stale(context):
    from koopman_nav.nodes.tracker_node import TrackerNode

    node = TrackerNode(context=context, parameter_overrides=[
        Parameter('detections_timeout_s', value=0.05)])
    node.tracks_pub, node.markers_pub = Published(), Published()
    try:
        now = node.get_clock().now().nanoseconds * 1e-9
        for k in range(4):
            node._update(_detections([[5.0, 0.0, 2.0]], now - 1.0 + 0.2 * k))
        node._on_timer()
        assert len(node.tracks_pub.messages) == 1
        node._detections_received_s -= 1.0  # perception fell silent a second ago
        node._on_timer()
    finally:
        node.destroy_node()
    assert len(node.tracks_pub.messages) == 1  # withheld: koopman_mpc sees stale tracks


def test_a_cloud_in_another_frame_is_rejected_and_a_huge_one_is_bounded(context, monkeypatch):
    from koopman_nav.nodes import perception_node
    from koopman_nav.perception import Pose

    node = perception_node.PerceptionNode(context=context, parameter_overrides=[
        Parameter('max_points', value=1000)])
    node.detections_pub = Published()
    seen = []
    real_detect = perception_node.detect

    def fake_detect(points, pose, config):
        seen.append(len(points))
        return real_detect(np.zeros((0, 3)), pose, config)

    monkeypatch.setattr(perception_node, 'detect', fake_detect)
    node._poses.append((5.0, Pose(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))))
    try:
        rng = np.random.default_rng(0)
        points = rng.uniform(-10.0, 10.0, (5000, 3))
        node._detect(conv.points_to_cloud(points, 'camera', 5.0))
        assert seen == [] and node.detections_pub.messages == []
        node._detect(conv.points_to_cloud(points, 'lidar', 5.0))
    finally:
        node.destroy_node()
    assert seen == [1000] and len(node.detections_pub.messages) == 1


def test_a_planner_exception_becomes_a_zero_command(context):
    from koopman_nav.nodes.koopman_mpc_node import KoopmanMpcNode

    node = KoopmanMpcNode(context=context)
    node.cmd_pub, node.plan_pub, node.markers_pub = Published(), Published(), Published()
    now = node._now_s()
    node._odom = (np.array([0.0, 0.0, 2.0]), np.zeros(3), now)
    node._tracks, node._tracks_stamp_s, node._tracks_received_s = [], now, now

    def broken(*args, **kwargs):
        raise RuntimeError('a bug in the planner')

    node.control.step = broken
    try:
        node._control()
        node._control()
    finally:
        node.destroy_node()
    commands = [conv.twist_to_velocity(m) for m in node.cmd_pub.messages]
    assert len(commands) == 2 and all(np.all(c == 0.0) for c in commands)


def test_implausible_odometry_and_goals_are_ignored(context):
    from geometry_msgs.msg import PoseStamped
    from koopman_nav.nodes.koopman_mpc_node import KoopmanMpcNode
    from rclpy.parameter import Parameter as RclpyParameter

    node = KoopmanMpcNode(context=context)
    node.cmd_pub, node.plan_pub, node.markers_pub = Published(), Published(), Published()
    try:
        good = conv.odometry_from_state([1.0, 0.0, 2.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                                        node._now_s())
        node._on_odom(good)
        accepted = node._odom
        for position, velocity in (([1e30, 0.0, 2.0], [0.0, 0.0, 0.0]),
                                   ([1.0, 0.0, 2.0], [1e30, 0.0, 0.0]),
                                   ([2.0e4, 0.0, 2.0], [0.0, 0.0, 0.0]),
                                   ([1.0, 0.0, 2.0], [60.0, 0.0, 0.0])):
            node._on_odom(conv.odometry_from_state(position, velocity, [0.0, 0.0, 0.0, 1.0],
                                                   node._now_s()))
            assert node._odom is accepted  # the last plausible odometry, which goes stale
        far = PoseStamped()
        far.pose.position.x = 1.0e9
        node._on_goal(far)
        assert node.goal.tolist() == [20.0, 0.0, 2.0]
        near = PoseStamped()
        near.pose.position.x, near.pose.position.z = 30.0, 2.5
        node._on_goal(near)
        assert node.goal.tolist() == [30.0, 0.0, 2.5]
        result = node._on_set_parameters([RclpyParameter('goal', value=[1.0e9, 0.0, 2.0])])
        assert not result.successful and 'max_coordinate_m' in result.reason
        assert node.goal.tolist() == [30.0, 0.0, 2.5]
    finally:
        node.destroy_node()
    with pytest.raises(ValueError, match='goal'):
        KoopmanMpcNode(context=context, parameter_overrides=[
            RclpyParameter('goal', value=[0.0, -5.0e4, 2.0])])
