"""The simulator node in-process: it publishes clouds and odometry, and a Twist moves the UAV."""

from pathlib import Path

from geometry_msgs.msg import Twist
from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.qos import COMMAND_QOS, SENSOR_QOS, STATE_QOS
from koopman_nav.nodes.simulator_node import SimulatorNode
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from ros_helpers import DEADLINE_S, spin_until
from sensor_msgs.msg import PointCloud2

pytestmark = pytest.mark.graph
SCENARIO = Path(__file__).resolve().parent.parent / 'config' / 'scenarios' / 'head_on.yaml'


@pytest.mark.parametrize('lockstep', [False, True])
def test_simulator_publishes_and_follows_cmd_vel(context, lockstep):
    simulator = SimulatorNode(context=context, parameter_overrides=[
        Parameter('scenario', value=str(SCENARIO)), Parameter('seed', value=3),
        Parameter('real_time_factor', value=4.0), Parameter('lockstep', value=lockstep),
        Parameter('wait_for_graph', value=False),
        Parameter('lidar.horizontal_samples', value=360)])
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(simulator)
    executor.add_node(probe)
    clouds, odoms, truths = [], [], []
    probe.create_subscription(PointCloud2, '/lidar/points', clouds.append, SENSOR_QOS)
    probe.create_subscription(Odometry, '/uav/odom', odoms.append, STATE_QOS)
    probe.create_subscription(PointCloud2, '/sim/obstacles', truths.append, STATE_QOS)
    cmd = probe.create_publisher(Twist, '/cmd_vel', COMMAND_QOS)
    try:
        spin_until(executor, lambda: cmd.get_subscription_count() > 0, 'the /cmd_vel match')
        bad = Twist()
        bad.linear.x = float('nan')
        cmd.publish(bad)  # dropped with a warning, never a crash
        start = None

        def moved():
            nonlocal start
            cmd.publish(conv.velocity_to_twist([1.0, 0.0, 0.0]))
            if odoms and start is None:
                start = conv.odometry_to_arrays(odoms[0])[0]
            return start is not None and (
                conv.odometry_to_arrays(odoms[-1])[0][0] - start[0] > 0.3)

        spin_until(executor, moved, 'the UAV to move 0.3 m along x')
        spin_until(executor, lambda: clouds and truths, 'a cloud and the ground truth')
    finally:
        executor.shutdown()
        probe.destroy_node()
        simulator.destroy_node()
    assert odoms[-1].header.frame_id == 'map' and odoms[-1].child_frame_id == 'base_link'
    points = conv.cloud_to_array(clouds[-1])
    assert clouds[-1].header.frame_id == 'lidar' and points.shape[0] > 0
    truth = conv.cloud_to_array(truths[-1], conv.OBSTACLE_FIELDS)
    assert truth.shape == (1, 7) and truth[0, 3] == pytest.approx(0.6)
    position, velocity, _, _ = conv.odometry_to_arrays(odoms[-1])
    assert velocity[0] > 0.0 and abs(position[1]) < 0.05
    assert np.isfinite(position).all()


def test_node_defaults_equal_the_parameter_file():
    from koopman_nav.nodes.simulator_node import default_scenario_path, NODE_PARAMETERS
    from koopman_nav.parameters import read_node_parameters

    path = Path(__file__).resolve().parent.parent / 'config' / 'koopman_nav.yaml'
    parameters = read_node_parameters(path, 'simulator')
    assert {name: parameters[name] for name in NODE_PARAMETERS} == {
        name: default for name, (default, _) in NODE_PARAMETERS.items()}
    assert default_scenario_path().is_file()


def test_lockstep_advances_one_period_per_command_and_publishes_clock(context):
    from koopman_nav.nodes.qos import CLOCK_QOS
    from rosgraph_msgs.msg import Clock as ClockMsg

    simulator = SimulatorNode(context=context, parameter_overrides=[
        Parameter('scenario', value=str(SCENARIO)), Parameter('lockstep', value=True),
        Parameter('wait_for_graph', value=False),
        Parameter('lockstep_timeout_s', value=DEADLINE_S), Parameter('use_sim_time', value=True),
        Parameter('lidar.horizontal_samples', value=360)])
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(simulator)
    executor.add_node(probe)
    clocks = []
    probe.create_subscription(ClockMsg, '/clock', clocks.append, CLOCK_QOS)
    cmd = probe.create_publisher(Twist, '/cmd_vel', COMMAND_QOS)
    period_s = simulator.scenario.ts
    try:
        spin_until(executor, lambda: cmd.get_subscription_count() > 0, 'the /cmd_vel match')
        for _ in range(40):  # no command yet: the world waits (its timeout is the deadline)
            executor.spin_once(timeout_sec=0.01)
        assert simulator.world.time_s == 0.0
        for periods in (1, 2):
            cmd.publish(conv.velocity_to_twist([0.5, 0.0, 0.0]))
            spin_until(executor, lambda: simulator.world.time_s > (periods - 0.5) * period_s,
                       f'lockstep period {periods}')
            assert simulator.world.time_s == pytest.approx(periods * period_s)
        spin_until(executor, lambda: clocks, 'a /clock message')
    finally:
        executor.shutdown()
        probe.destroy_node()
        simulator.destroy_node()
    last = clocks[-1].clock
    assert last.sec + last.nanosec * 1e-9 <= 2 * period_s + 1e-9


def test_transforms_go_out_with_the_odometry_where_tf2_ros_exists(context, monkeypatch):
    """
    Check that the transforms go out with the odometry where tf2_ros exists.

    tf2_ros is not on PyPI: stand-in broadcasters record what real ones would send: map ->
    base_link with every odometry on /tf, the LiDAR mount once on /tf_static.
    """
    import math
    import sys
    import types

    sent, static = [], []

    class Broadcaster:
        def __init__(self, node):
            self.node = node

        def sendTransform(self, transforms):  # noqa: N802 (tf2_ros's name)
            sent.extend(transforms if isinstance(transforms, list) else [transforms])

    class StaticBroadcaster(Broadcaster):
        def sendTransform(self, transforms):  # noqa: N802
            static.extend(transforms if isinstance(transforms, list) else [transforms])

    monkeypatch.setitem(sys.modules, 'tf2_ros', types.SimpleNamespace(
        TransformBroadcaster=Broadcaster, StaticTransformBroadcaster=StaticBroadcaster))
    simulator = SimulatorNode(context=context, parameter_overrides=[
        Parameter('scenario', value=str(SCENARIO)), Parameter('lidar.horizontal_samples',
                                                              value=360),
        Parameter('lidar_mount.translation_m', value=[0.1, 0.0, 0.0]),
        Parameter('lidar_mount.rpy_deg', value=[0.0, 10.0, 0.0])])
    try:
        for _ in range(3):
            simulator._advance(0.02)  # one odometry period each (50 Hz)
    finally:
        simulator.destroy_node()
    assert [(t.header.frame_id, t.child_frame_id) for t in sent] == [('map', 'base_link')] * 3
    start = simulator.scenario.uav.start
    first = sent[0].transform.translation
    assert [first.x, first.y, first.z] == pytest.approx(start, abs=0.01)
    assert len(static) == 1 and (static[0].header.frame_id, static[0].child_frame_id) == (
        'base_link', 'lidar')
    mount = static[0].transform
    assert mount.translation.x == pytest.approx(0.1)
    assert mount.rotation.y == pytest.approx(math.sin(math.radians(10.0) / 2))


def _external_simulator(context, **overrides):
    from koopman_nav.nodes.qos import LATCHED_QOS
    from rclpy.clock import Clock, ClockType
    from std_msgs.msg import String

    simulator = SimulatorNode(context=context, parameter_overrides=[
        Parameter('scenario', value=str(SCENARIO)), Parameter('vehicle', value='external'),
        Parameter('wait_for_graph', value=False),
        Parameter('lidar.horizontal_samples', value=360)]
        + [Parameter(name, value=value) for name, value in overrides.items()])
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(simulator)
    executor.add_node(probe)
    received = {'clouds': [], 'missions': []}
    probe.create_subscription(PointCloud2, '/lidar/points', received['clouds'].append,
                              SENSOR_QOS)
    probe.create_subscription(String, '/sim/mission',
                              lambda msg: received['missions'].append(
                                  conv.mission_from_msg(msg)), LATCHED_QOS)
    odom_pub = probe.create_publisher(Odometry, '/uav/odom', STATE_QOS)
    state_pub = probe.create_publisher(String, '/px4_bridge/state', LATCHED_QOS)
    steady = Clock(clock_type=ClockType.STEADY_TIME)

    def publish_odom(position):
        stamp_s = probe.get_clock().now().nanoseconds * 1e-9
        odom_pub.publish(conv.odometry_from_state(position, np.zeros(3),
                                                  [0.0, 0.0, 0.0, 1.0], stamp_s))
        return stamp_s

    return simulator, probe, executor, received, publish_odom, state_pub, steady


def test_an_external_vehicle_that_starts_late_gets_scans_stamped_on_its_own_clock(context):
    """
    Check that an external vehicle that starts late gets scans stamped on its own clock.

    The world starts at 'tracking' seconds after launch: the scans are stamped then, as the
    vehicle's odometry, so perception finds the pose of every scan.
    """
    from std_msgs.msg import String

    simulator, probe, executor, received, publish_odom, state_pub, steady = (
        _external_simulator(context))
    start = np.asarray(simulator.scenario.uav.start, dtype=float)
    try:
        spin_until(executor, lambda: state_pub.get_subscription_count() > 0, 'the state match')
        created = steady.now().nanoseconds * 1e-9
        spin_until(executor, lambda: (publish_odom(start) and steady.now().nanoseconds * 1e-9
                                      - created > 1.5), 'a take-off of 1.5 s')
        assert simulator.world.time_s == 0.0 and not received['clouds']  # not started yet
        state_pub.publish(String(data='tracking'))
        stamps = []

        def scans():
            stamps.append(publish_odom(start))
            return len(received['clouds']) >= 5

        spin_until(executor, scans, 'five scans')
    finally:
        executor.shutdown()
        probe.destroy_node()
        simulator.destroy_node()
    odom_stamps = np.array(stamps)
    for cloud in received['clouds']:
        stamp = conv.stamp_to_seconds(cloud.header.stamp)
        assert np.min(np.abs(odom_stamps - stamp)) < 0.1  # perception's max_pose_age_s


def test_a_vehicle_whose_odometry_stops_ends_the_mission_as_lost_not_in_a_collision(context):
    from std_msgs.msg import String

    simulator, probe, executor, received, publish_odom, state_pub, steady = (
        _external_simulator(context, vehicle_timeout_s=0.5))
    start = np.asarray(simulator.scenario.uav.start, dtype=float)
    try:
        spin_until(executor, lambda: state_pub.get_subscription_count() > 0, 'the state match')
        state_pub.publish(String(data='tracking'))
        spin_until(executor, lambda: publish_odom(start) and len(received['clouds']) >= 2,
                   'flying')
        spin_until(executor, lambda: received['missions'] and received['missions'][-1].outcome
                   == 'vehicle_lost', 'vehicle_lost after the odometry stopped')
        frozen = simulator.world.time_s
        spin_until(executor, lambda: len(received['missions']) > 0 and
                   steady.now().nanoseconds > 0 and simulator.world.time_s == frozen
                   and executor.spin_once(timeout_sec=0.3) is None, 'the world stopped')
    finally:
        executor.shutdown()
        probe.destroy_node()
        simulator.destroy_node()
    assert simulator.world.time_s == frozen
    assert all(m.outcome in ('flying', 'vehicle_lost') for m in received['missions'])
    assert received['missions'][-1].collisions == 0


def test_the_final_outcome_is_latched(context):
    from std_msgs.msg import String

    simulator, probe, executor, received, publish_odom, state_pub, steady = (
        _external_simulator(context))
    goal = np.asarray(simulator.scenario.uav.goal, dtype=float)
    try:
        spin_until(executor, lambda: state_pub.get_subscription_count() > 0, 'the state match')
        state_pub.publish(String(data='tracking'))
        spin_until(executor, lambda: publish_odom(goal) and received['missions'] and
                   received['missions'][-1].outcome == 'goal_reached', 'the goal')
        count = len(received['missions'])
        spin_until(executor, lambda: publish_odom(goal + [2.0, 0.0, 0.0]) and
                   len(received['missions']) > count + 3, 'reports after leaving the goal')
    finally:
        executor.shutdown()
        probe.destroy_node()
        simulator.destroy_node()
    outcomes = [m.outcome for m in received['missions']]
    first = outcomes.index('goal_reached')
    assert set(outcomes[first:]) == {'goal_reached'}


def test_the_simulator_node_honours_the_scenario_faults_and_lidar_rate(context, tmp_path):
    """
    Check that the simulator node honours the scenario's faults and LiDAR rate.

    lidar.rate_hz 2, 50 % frame drops and 0.1 s scan latency: fewer clouds, each stamped with its
    capture instant, published 0.1 s of world time after it.
    """
    import yaml

    text = yaml.safe_load(SCENARIO.read_text(encoding='utf-8'))
    text['lidar'] = {**text.get('lidar', {}), 'rate_hz': 2.0}
    text['faults'] = {'lidar_drop_probability': 0.5, 'scan_latency_s': 0.1}
    path = tmp_path / 'faulty.yaml'
    path.write_text(yaml.safe_dump(text), encoding='utf-8')
    simulator = SimulatorNode(context=context, parameter_overrides=[
        Parameter('scenario', value=str(path)), Parameter('lidar.horizontal_samples',
                                                          value=360),
        Parameter('use_sim_time', value=True)])
    sent = []

    class Clouds:
        def publish(self, msg):
            sent.append((conv.stamp_to_seconds(msg.header.stamp), simulator.world.time_s))

    simulator.lidar_pub = Clouds()
    try:
        for _ in range(1000):  # 10 s of world time
            simulator._advance(0.01)
    finally:
        simulator.destroy_node()
    assert 3 <= len(sent) <= 17  # 20 revolutions at 2 Hz, about half of them dropped
    for stamp_s, published_at_s in sent:
        assert published_at_s - stamp_s == pytest.approx(0.1, abs=0.011)
        assert round(stamp_s * 2.0, 6) == pytest.approx(round(stamp_s * 2.0), abs=0.03)
