"""
The perception_module and obstacle_tracker nodes in-process.

A simulator cloud in, detections and tracks out; a malformed cloud and a scan without a pose
are skipped; with odometry the tracker keeps a track out of the LiDAR's view coasting past
delete_after_s.
"""

from __future__ import annotations

from pathlib import Path
import types

from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.perception_node import PerceptionNode
from koopman_nav.nodes.qos import SENSOR_QOS, STATE_QOS
from koopman_nav.nodes.tracker_node import TrackerNode
from koopman_nav.sim import load_scenario, World
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from ros_helpers import spin_until
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

pytestmark = pytest.mark.graph
SCENARIOS = Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
SCENARIO = SCENARIOS / 'paper_three_movers.yaml'


def test_cloud_in_detections_then_tracks_out(context):
    perception = PerceptionNode(context=context)
    tracker = TrackerNode(context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in (perception, tracker, probe):
        executor.add_node(node)
    detections, tracks, markers = [], [], []
    probe.create_subscription(PointCloud2, '/obstacles/detections', detections.append,
                              STATE_QOS)
    probe.create_subscription(PointCloud2, '/obstacles/tracks', tracks.append, STATE_QOS)
    probe.create_subscription(MarkerArray, '/obstacles/markers', markers.append, STATE_QOS)
    clouds = probe.create_publisher(PointCloud2, '/lidar/points', SENSOR_QOS)
    odom = probe.create_publisher(Odometry, '/uav/odom', STATE_QOS)
    world = World(load_scenario(SCENARIO), seed=1)
    try:
        spin_until(executor, lambda: (clouds.get_subscription_count() > 0
                                      and odom.get_subscription_count() > 0
                                      and probe.count_publishers('/obstacles/tracks') > 0),
                   'the topics to match')
        scan = world.lidar_scan()
        clouds.publish(conv.points_to_cloud(scan.points, 'lidar', 1.0))  # no pose yet: skipped
        bad = conv.points_to_cloud(scan.points, 'lidar', 1.0)
        bad.data = bad.data[:-4]
        clouds.publish(bad)
        stamp_s = 1.0
        sent = 0

        def tracked():
            nonlocal stamp_s, sent
            if sent == len(detections):  # one scan in flight at a time
                world.step(None, 0.2)
                stamp_s += 0.2
                scan = world.lidar_scan()
                odom.publish(conv.odometry_from_state(scan.position, np.zeros(3),
                                                      scan.orientation, stamp_s))
                clouds.publish(conv.points_to_cloud(scan.points, 'lidar', stamp_s))
                sent += 1
            return bool(markers) and any(m.width > 0 for m in tracks)

        spin_until(executor, tracked, 'detections and then confirmed tracks')
    finally:
        executor.shutdown()
        for node in (probe, tracker, perception):
            node.destroy_node()
    found = conv.cloud_to_array(detections[-1], conv.DETECTION_FIELDS)
    assert detections[-1].header.frame_id == 'map' and found.shape[0] >= 2
    truth = world.obstacles_truth()
    near = np.min(np.linalg.norm(found[:, None, :3] - truth.centers[None], axis=2), axis=1)
    assert np.all(near < 0.5)
    rows = conv.cloud_to_array([m for m in tracks if m.width][-1], conv.TRACK_FIELDS)
    assert np.all(rows[:, 1] >= -1e-3) and np.all(rows[:, 5] > 0.0)
    assert markers and markers[-1].markers[0].action == markers[-1].markers[0].DELETEALL


@pytest.fixture
def perception_graph(context):
    """
    Return a perception node and a probe on one executor, matched, with a paper-mission scan.

    The probe publishes ``clouds`` and ``odom`` and collects ``detections``; the nodes are
    destroyed afterwards.
    """
    perception = PerceptionNode(context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in (perception, probe):
        executor.add_node(node)
    detections = []
    probe.create_subscription(PointCloud2, '/obstacles/detections', detections.append,
                              STATE_QOS)
    clouds = probe.create_publisher(PointCloud2, '/lidar/points', SENSOR_QOS)
    odom = probe.create_publisher(Odometry, '/uav/odom', STATE_QOS)
    try:
        spin_until(executor, lambda: (clouds.get_subscription_count() > 0
                                      and odom.get_subscription_count() > 0
                                      and probe.count_publishers('/obstacles/detections')),
                   'the topics to match')
        yield types.SimpleNamespace(
            perception=perception, executor=executor, detections=detections, clouds=clouds,
            odom=odom, scan=World(load_scenario(SCENARIO), seed=1).lidar_scan())
    finally:
        executor.shutdown()
        for node in (probe, perception):
            node.destroy_node()


def test_perception_node_reads_a_driver_layout_cloud(perception_graph):
    """
    Check that the perception node reads a driver layout cloud.

    An organised ouster-ros layout (lidar_layouts.py) whose x y z are big-endian FLOAT64, with NaN
    and (0, 0, 0) no-return cells: the node detects what it detects in the plain cloud of the same
    scan.
    """
    from lidar_layouts import driver_cloud, OUSTER_LAYOUT, OUSTER_POINT_STEP
    from sensor_msgs.msg import PointField

    executor, detections, clouds, odom = (perception_graph.executor, perception_graph.detections,
                                          perception_graph.clouds, perception_graph.odom)
    scan = perception_graph.scan
    height = 16
    width = len(scan.points) * 3 // 2 // height + 2
    cells = np.full((height * width, 3), np.nan)  # NaN cells at the end
    cells[1::3] = 0.0  # every third cell a (0, 0, 0) no-return
    cells[np.flatnonzero(np.arange(height * width) % 3 != 1)[:len(scan.points)]] = scan.points
    layout = [(name, PointField.FLOAT64, 8 * axis) for axis, name in enumerate('xyz')]
    layout += [(name, kind, offset + 8) for name, kind, offset in OUSTER_LAYOUT
               if name not in ('x', 'y', 'z')]
    values = {name: cells[:, axis] for axis, name in enumerate('xyz')}
    values['ring'] = np.repeat(np.arange(height), width)
    driver = driver_cloud(layout, OUSTER_POINT_STEP + 8, values, height, width, bigendian=True)
    driver.header = conv.points_to_cloud(scan.points, 'lidar', 2.0).header
    for stamp_s, msg in ((1.0, conv.points_to_cloud(scan.points, 'lidar', 1.0)),
                         (2.0, driver)):
        odom.publish(conv.odometry_from_state(scan.position, np.zeros(3),
                                              scan.orientation, stamp_s))
        clouds.publish(msg)
        count = len(detections) + 1
        spin_until(executor, lambda: len(detections) == count, f'detections at {stamp_s}')
    plain, read = (conv.cloud_to_array(msg, conv.DETECTION_FIELDS) for msg in detections)
    assert plain.shape[0] >= 2 and np.array_equal(read, plain)


def test_a_scan_waiting_for_its_odometry_is_one_cycle_not_two(perception_graph):
    """
    Check that a scan published before its odometry counts as one cycle, when it is processed.

    The scan waits in the node's queue until the odometry of its instant arrives; the cycle
    times hold that one processing, not also the cheap enqueue (which would halve the p50).
    """
    graph = perception_graph
    perception, executor, detections = graph.perception, graph.executor, graph.detections
    scan = graph.scan
    graph.clouds.publish(conv.points_to_cloud(scan.points, 'lidar', 1.0))
    spin_until(executor, lambda: len(perception._waiting) == 1, 'the scan to wait')
    assert perception.cycle_times.durations_s == [] and not detections
    graph.odom.publish(conv.odometry_from_state(scan.position, np.zeros(3), scan.orientation,
                                                1.0))
    spin_until(executor, lambda: len(detections) == 1, 'the detections')
    assert len(perception.cycle_times.durations_s) == 1
    stages = perception.cycle_times.series_s('stage.convert')
    assert len(stages) == 1 and perception.cycle_times.durations_s[0] >= stages[0]


def _feed_tracker(context, with_odometry):
    """
    Feed the tracker node an obstacle out of the beams and return its Tracker afterwards.

    The obstacle is 3 m above the UAV (out of the +-15 deg beams), detected in 4 scans, then in
    none for 2 s (> delete_after_s).
    """
    tracker = TrackerNode(context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in (tracker, probe):
        executor.add_node(node)
    clouds = probe.create_publisher(PointCloud2, '/obstacles/detections', STATE_QOS)
    odom = probe.create_publisher(Odometry, '/uav/odom', STATE_QOS)
    scans, seen = 14, 4
    stamps = [1.0 + 0.2 * k for k in range(scans)]
    try:
        spin_until(executor, lambda: (clouds.get_subscription_count() > 0
                                      and odom.get_subscription_count() > 0),
                   'the topics to match')
        if with_odometry:
            for stamp_s in stamps:
                odom.publish(conv.odometry_from_state(np.zeros(3), np.zeros(3),
                                                      [0.0, 0.0, 0.0, 1.0], stamp_s))
            spin_until(executor, lambda: len(tracker._poses) == scans, 'the odometry')
        for k, stamp_s in enumerate(stamps):
            values = np.array([[1.0, 0.0, 3.0, 0.5]]) if k < seen else np.zeros((0, 4))
            clouds.publish(conv.array_to_cloud(values, conv.DETECTION_FIELDS, 'map', stamp_s))
            spin_until(executor, lambda: tracker.tracker.stats.updates == k + 1,
                       f'detections {k}')
    finally:
        executor.shutdown()
        for node in (probe, tracker):
            node.destroy_node()
    return tracker.tracker


def test_tracker_node_keeps_a_track_out_of_view_with_odometry(context):
    blind = _feed_tracker(context, with_odometry=False)
    assert blind.tracks == [] and blind.stats.hidden_misses == 0
    aware = _feed_tracker(context, with_odometry=True)
    assert [(t.track_id, t.confirmed) for t in aware.tracks] == [(1, True)]
    assert aware.stats.hidden_misses == 10


def test_node_parameters_equal_the_parameter_file():
    from dataclasses import fields

    from koopman_nav.extrinsics import SensorMount
    from koopman_nav.nodes import perception_node, tracker_node
    from koopman_nav.parameters import read_node_parameters
    from koopman_nav.perception import PerceptionConfig
    from koopman_nav.tracking import TrackerConfig

    path = Path(__file__).resolve().parent.parent / 'config' / 'koopman_nav.yaml'
    for node, prefix, config_type, extra in (
            ('perception_module', 'perception', PerceptionConfig,
             perception_node.NODE_PARAMETERS),
            ('obstacle_tracker', 'tracking', TrackerConfig, tracker_node.NODE_PARAMETERS)):
        params = read_node_parameters(path, node)
        expected = {name: default for name, (default, _) in extra.items()}
        expected.update({f'{prefix}.{f.name}': list(f.default) if isinstance(f.default, tuple)
                         else f.default for f in fields(config_type)})
        expected.update({f'lidar_mount.{f.name}': list(f.default) for f in fields(SensorMount)})
        assert params == expected, node
        assert config_type.from_parameters(params, prefix) == config_type()
