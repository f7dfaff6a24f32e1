"""
End-to-end latency and node overheads (issue 16), as behaviour.

The timings reach /diagnostics and the launcher's summary, the MPC measures the latency of the
scans it plans from, the wall time of a stamp under sim time, markers only for subscribers,
the 10 Hz overlay. No timing is asserted.
"""

from pathlib import Path
import time

from koopman_nav import ros_conversions as conv
from koopman_nav.launch import format_summary, Outcome
from koopman_nav.parameters import flatten, merge_parameter_files, read_node_parameters
from koopman_nav.sim import load_scenario, MissionStatus
import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG = REPO_ROOT / 'config'


def _figures(count=5.0):
    return {'count': count, 'p50_ms': 1.0, 'p95_ms': 1.5, 'p99_ms': 2.0, 'max_ms': 3.0}


def test_diagnostics_carry_the_series_and_the_cycle_parsing_is_unchanged():
    msg = conv.cycle_diagnostics('koopman_mpc', [0.001, 0.002], 3.0, count=7, series={
        'latency': ([0.010, 0.020, 0.030], 9), 'stage.qp': ([0.001], 1), 'share': ([], 0)})
    cycles = conv.cycle_times_from_diagnostics(msg)
    assert set(cycles) == {'koopman_mpc'} and set(cycles['koopman_mpc']) == set(conv.CYCLE_KEYS)
    assert cycles['koopman_mpc']['count'] == 7
    series = conv.series_from_diagnostics(msg)['koopman_mpc']
    assert set(series) == {'latency', 'stage.qp', 'share'}
    assert set(series['latency']) == set(conv.SERIES_KEYS)
    assert series['latency']['count'] == 9 and series['latency']['max_ms'] == pytest.approx(30.0)
    assert series['latency']['p50_ms'] == pytest.approx(20.0)
    assert series['share']['count'] == 0 and np.isnan(series['share']['p50_ms'])
    with pytest.raises(ValueError, match='cycle'):
        conv.cycle_diagnostics('n', [], 0.0, series={'cycle': ([], 0)})


def test_the_summary_holds_the_latency_its_shares_and_the_stages():
    status = MissionStatus(time_s=4.0, outcome='goal_reached', distance_to_goal_m=0.2,
                           clearance_m=1.5, min_clearance_m=0.75, collisions=0,
                           position=np.array([1.0, 2.0, 3.0]))
    outcome = Outcome('goal_reached', status, cycle_ms={'koopman_mpc': _figures()},
                      timings_ms={'koopman_mpc': {'latency': _figures(), 'share': _figures(),
                                                  'stage.qp': _figures(), 'cpu': _figures()},
                                  'perception_module': {'share': _figures(),
                                                        'stage.clustering': _figures()}})
    summary = outcome.summary()
    assert set(summary['latency_ms']) == set(conv.SERIES_KEYS)
    assert set(summary['latency_share_ms']) == {'koopman_mpc', 'perception_module'}
    assert summary['stage_ms'] == {'koopman_mpc': {'qp': _figures()},
                                   'perception_module': {'clustering': _figures()}}
    assert set(summary['cycle_cpu_ms']) == {'koopman_mpc'}
    lines = format_summary(outcome)
    assert any(line.startswith('end-to-end latency (scan stamp -> /cmd_vel): p50 1.00 ms, '
                               'p95 1.50 ms, max 3.00 ms') for line in lines)
    assert any(line.startswith('latency share perception_module: p50 1.00 ms') for line in lines)
    assert any(line.startswith('stages perception_module (p50 / p99 ms): clustering 1.00 / 2.00')
               for line in lines)
    bare = Outcome('timeout', None)
    assert bare.summary()['latency_ms'] is None
    assert 'end-to-end latency (scan stamp -> /cmd_vel): not measured' in format_summary(bare)


def test_the_10hz_overlay_sets_ts_everywhere_and_names_only_known_parameters(tmp_path):
    base = CONFIG / 'koopman_nav.yaml'
    overlay = CONFIG / 'rate_10hz.yaml'
    merged = merge_parameter_files(base, overlay)
    for node, section in merge_parameter_files(overlay).items():
        known = set(flatten(merge_parameter_files(base)[node]['ros__parameters']))
        assert set(flatten(section['ros__parameters'])) <= known, node
    assert merged['koopman_mpc']['ros__parameters']['mpc']['ts'] == 0.1
    assert merged['koopman_mpc']['ros__parameters']['mpc']['horizon_steps'] == 15  # kept
    path = tmp_path / 'merged.yaml'
    import yaml
    path.write_text(yaml.safe_dump(merged))
    assert read_node_parameters(path, 'koopman_mpc')['prediction.ts'] == 0.1
    assert read_node_parameters(path, 'obstacle_tracker')['tracking.ts'] == 0.1
    assert read_node_parameters(path, 'simulator')['lidar.rate_hz'] == 20.0
    scenario = load_scenario(CONFIG / 'scenarios' / 'paper_three_movers_10hz.yaml')
    paper = load_scenario(CONFIG / 'scenarios' / 'paper_three_movers.yaml')
    assert scenario.ts == 0.1 and scenario.lidar.rate_hz == 20.0
    assert scenario.obstacles == paper.obstacles and scenario.uav == paper.uav


# --- the nodes in-process ------------------------------------------------------------------------

def _track_rows(positions, radius, ts=0.2):
    ages = ts * np.arange(len(positions) - 1, -1, -1)
    return np.column_stack([np.full(len(positions), 1), ages, positions,
                            np.full(len(positions), radius)])


@pytest.mark.graph
def test_the_mpc_plans_on_new_tracks_records_the_latency_and_markers_only_for_subscribers(
        context, monkeypatch):
    from geometry_msgs.msg import Twist
    from koopman_nav.nodes.koopman_mpc_node import KoopmanMpcNode
    from koopman_nav.nodes.qos import COMMAND_QOS, STATE_QOS
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from ros_helpers import spin_until
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    built = []
    original = conv.control_output_to_markers
    monkeypatch.setattr(conv, 'control_output_to_markers',
                        lambda *args: built.append(1) or original(*args))
    node = KoopmanMpcNode(context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    commands = []
    probe.create_subscription(Twist, '/cmd_vel', commands.append, COMMAND_QOS)
    odom = probe.create_publisher(Odometry, '/uav/odom', STATE_QOS)
    tracks = probe.create_publisher(PointCloud2, '/obstacles/tracks', STATE_QOS)
    rows = _track_rows(np.tile([4.0, 0.0, 2.0], (20, 1)), 0.5)
    sent = []

    def publish_tracks():
        stamp_s = node.get_clock().now().nanoseconds * 1e-9  # a scan taken now
        odom.publish(conv.odometry_from_state([0.0, 0.0, 2.0], np.zeros(3),
                                              [0.0, 0.0, 0.0, 1.0], stamp_s))
        tracks.publish(conv.array_to_cloud(rows, conv.TRACK_FIELDS, 'map', stamp_s))
        sent.append(stamp_s)

    try:
        spin_until(executor, lambda: odom.get_subscription_count() > 0
                   and tracks.get_subscription_count() > 0, 'the MPC subscribing')

        def latencies(count):
            def enough():
                if not sent or time.monotonic() - enough.last > 0.25:
                    publish_tracks()
                    enough.last = time.monotonic()
                return len(node.cycle_times.series_s('latency')) >= count
            enough.last = 0.0
            return enough

        spin_until(executor, latencies(3), 'three scans planned from')
        latency = node.cycle_times.series_s('latency')
        assert all(0.0 <= value < 10.0 for value in latency)  # now - scan stamp [s]
        assert node.cycle_times.series_s('share')
        for stage in ('stage.convert', 'stage.prediction', 'stage.qp', 'stage.publish'):
            assert node.cycle_times.series_s(stage), stage
        assert node.cycle_times.series_s('cpu')
        assert not built, 'markers built with no subscriber'
        markers = []
        probe.create_subscription(MarkerArray, '/koopman_mpc/markers', markers.append,
                                  STATE_QOS)
        spin_until(executor, lambda: node.markers_pub.get_subscription_count() > 0,
                   'the marker subscription matching')
        more = latencies(len(node.cycle_times.series_s('latency')) + 1)
        spin_until(executor, lambda: more() and bool(markers), 'markers once subscribed')
        assert built
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()


@pytest.mark.graph
def test_the_tracker_publishes_on_detections_and_markers_only_for_subscribers(
        context, monkeypatch):
    from koopman_nav.nodes import tracker_node
    from koopman_nav.nodes.qos import STATE_QOS
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from ros_helpers import spin_until
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray

    built = []
    original = conv.tracks_to_markers
    monkeypatch.setattr(conv, 'tracks_to_markers',
                        lambda *args: built.append(1) or original(*args))
    # a timer far slower than the detections: every tracks message is one per detections
    node = tracker_node.TrackerNode(context=context, parameter_overrides=[
        Parameter('publish_rate_hz', value=0.1)])
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    tracks = []
    probe.create_subscription(PointCloud2, '/obstacles/tracks', tracks.append, STATE_QOS)
    detections = probe.create_publisher(PointCloud2, '/obstacles/detections', STATE_QOS)
    stamps = []

    def feed():
        stamp_s = 10.0 + 0.2 * len(stamps)
        detections.publish(conv.array_to_cloud([[5.0, 0.0, 2.0, 0.5]], conv.DETECTION_FIELDS,
                                               'map', stamp_s))
        stamps.append(stamp_s)

    try:
        spin_until(executor, lambda: detections.get_subscription_count() > 0
                   and node.tracks_pub.get_subscription_count() > 0, 'the tracker matching')

        def stamped(count):
            def enough():
                if len(tracks) >= len(stamps):
                    feed()
                return len(tracks) >= count
            return enough

        spin_until(executor, stamped(5), 'tracks for every detections message')
        published = [conv.stamp_to_seconds(msg.header.stamp) for msg in tracks]
        assert published == stamps[:len(published)]  # one each, with the detections' stamp
        assert any(msg.width > 0 for msg in tracks)  # confirmed after three hits
        assert node.cycle_times.series_s('share') and node.cycle_times.series_s('stage.track')
        assert not built, 'markers built with no subscriber'
        markers = []
        probe.create_subscription(MarkerArray, '/obstacles/markers', markers.append, STATE_QOS)
        spin_until(executor, lambda: node.markers_pub.get_subscription_count() > 0,
                   'the marker subscription matching')
        more = stamped(len(tracks) + 1)
        spin_until(executor, lambda: more() and bool(markers), 'markers once subscribed')
        assert built
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()


@pytest.mark.graph
def test_the_wall_time_of_a_stamp_under_sim_time_comes_from_clock(context):
    from koopman_nav.nodes.common import StampWallClock
    from koopman_nav.nodes.qos import CLOCK_QOS
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from ros_helpers import spin_until
    from rosgraph_msgs.msg import Clock as ClockMsg

    node = rclpy.create_node('sim_timed', context=context, parameter_overrides=[
        Parameter('use_sim_time', value=True)])
    plain = rclpy.create_node('wall_timed', context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    for each in (node, plain, probe):
        executor.add_node(each)
    clock = probe.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
    try:
        stamps = StampWallClock(node)
        assert stamps.sim_time and StampWallClock(plain).wall_ns_of(123) == 123
        known = []
        stamps.when_known(2_400_000_000, known.append)  # asked before /clock got there
        spin_until(executor, lambda: clock.get_subscription_count() > 0, '/clock matching')
        before = time.time_ns()
        clock.publish(ClockMsg(clock=conv.seconds_to_stamp(2.4)))
        spin_until(executor, lambda: bool(known), 'the deferred wall time')
        assert before - 1_000_000_000 <= known[0] <= time.time_ns()
        assert stamps.wall_ns_of(2_400_000_000) == known[0]
        assert stamps.wall_ns_of(2_600_000_000) is None
    finally:
        executor.shutdown()
        for each in (node, plain, probe):
            each.destroy_node()


def test_the_cycle_benchmark_prints_each_figure_with_the_issue_s_and_the_target():
    from koopman_nav.bench import cycle

    figures = {'count': 50.0, 'p50_ms': 4.0, 'p95_ms': 6.0, 'p99_ms': 8.0, 'max_ms': 9.0}
    summary = {'outcome': 'goal_reached', 'time_to_goal_s': 11.4, 'collisions': 0,
               'min_clearance_m': 0.7, 'cycle_ms': {'perception_module': figures,
                                                    'koopman_mpc': {**figures, 'p99_ms': 12.0}},
               'cycle_cpu_ms': {'perception_module': figures}, 'latency_ms': figures,
               'latency_share_ms': {'koopman_mpc': figures},
               'stage_ms': {'koopman_mpc': {'qp': figures}}}
    lines = cycle.graph_lines(summary)
    perception = next(line for line in lines if line.startswith('perception_module'))
    assert '12.7/65.4/77.6' in perception and 'x3.17/x8.18/x8.62' in perception
    assert perception.endswith('5 / 10 ms: met')
    assert next(line for line in lines if line.startswith('koopman_mpc')).endswith('missed')
    assert any('end-to-end' in line and 'p95 6.00' in line and line.endswith('met')
               for line in lines)
    metrics = {'real_time_factor': 25.0, 'steps': 54, 'wall_s': 0.43, 'reached_goal': True,
               'collisions': 0, 'latency_ms': {'p50': 5.0, 'p95': 7.0, 'max': 9.0}}
    line = cycle.evaluator_line('paper_three_movers', metrics, [20.0, 25.0, 30.0])
    assert '25.0x real time (median of 3 runs' in line and 'target 20x: met' in line
    slow = {**metrics, 'real_time_factor': 12.0}
    assert 'target 20x: missed' in cycle.evaluator_line('paper_three_movers', slow)
    # The 10 Hz twin has no real-time target: its budget is the cycle's, shown per step.
    twin = cycle.evaluator_line('paper_three_movers_10hz', slow)
    assert 'no target at 10 Hz' in twin and 'per step 7.96 ms' in twin and 'missed' not in twin
    assert cycle.ratio(9.9, None) == '-' and cycle.ratio(10.0, 5.0) == 'x2.00'
    assert cycle.main(['--no-graph', '--no-evaluator']) == 0
