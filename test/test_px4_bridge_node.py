"""The px4_bridge node in-process, flying the PX4-like test vehicle over MAVLink on 127.0.0.1."""

from dataclasses import fields
from pathlib import Path
import socket
import threading
import time

from geometry_msgs.msg import PoseStamped, Twist
from koopman_nav import ros_conversions as conv
from koopman_nav.mavlink import BridgeConfig
from koopman_nav.mavlink.fake_vehicle import FakeVehicle, FakeVehicleConfig, IDEAL
from koopman_nav.mavlink.frames import ned_to_enu
from koopman_nav.mavlink.protocol import Px4AutoSubMode, Px4MainMode
from koopman_nav.nodes.px4_bridge_node import GROUPS, NODE_PARAMETERS, Px4BridgeNode
from koopman_nav.nodes.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from koopman_nav.parameters import read_node_parameters
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from ros_helpers import spin_until
from std_msgs.msg import String

pytestmark = pytest.mark.graph
CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'koopman_nav.yaml'
TAKEOFF_M = 1.0  # [m] a short climb keeps the test quick


def test_node_parameters_equal_the_parameter_file():
    parameters = read_node_parameters(CONFIG, 'px4_bridge')
    declared = {name: default for name, (default, _) in NODE_PARAMETERS.items()}
    for prefix, config_type in GROUPS:
        defaults = config_type()
        declared.update({f'{prefix}.{f.name}': getattr(defaults, f.name)
                         for f in fields(config_type)})
    assert set(parameters) == set(declared)
    for name, default in declared.items():
        expected = list(default) if isinstance(default, tuple) else default
        assert parameters[name] == expected, name
        assert type(parameters[name]) is type(expected), name  # 2.0, not 2, for floats
    BridgeConfig.from_parameters(parameters, 'bridge')


def _probe(context, node):
    """
    Make a probe node beside ``node`` on one executor.

    It records /px4_bridge/state and /uav/odom; returns (probe, executor, states, odometry
    messages).
    """
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    states, odoms = [], []
    probe.create_subscription(String, '/px4_bridge/state', lambda m: states.append(m.data),
                              LATCHED_QOS)
    probe.create_subscription(Odometry, '/uav/odom', odoms.append, STATE_QOS)
    return probe, executor, states, odoms


def test_node_without_a_vehicle_waits_for_its_heartbeat(context):
    node = Px4BridgeNode(context=context, parameter_overrides=[
        Parameter('bridge.connection', value=f'udpin:127.0.0.1:{_free_udp_port()}')])
    probe, executor, states, odoms = _probe(context, node)
    try:
        spin_until(executor, lambda: states, 'the latched state')
        start = time.monotonic()
        spin_until(executor, lambda: time.monotonic() - start > 1.0, 'a second of waiting')
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()
    assert states == ['waiting_for_heartbeat'] and not odoms
    assert len(node.cycle_times.durations_s) > 10  # the timer kept stepping the bridge


def _free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_node_flies_the_vehicle_publishes_enu_odometry_and_follows_cmd_vel(context):
    port = _free_udp_port()
    vehicle = FakeVehicle(FakeVehicleConfig(**{**IDEAL, 'remote_port': port}))
    node = Px4BridgeNode(context=context, parameter_overrides=[
        Parameter('bridge.connection', value=f'udpin:127.0.0.1:{port}'),
        Parameter('bridge.takeoff_altitude_m', value=TAKEOFF_M),
        Parameter('goal', value=[50.0, 0.0, 1.0])])
    probe, executor, states, odoms = _probe(context, node)
    cmd_vel = probe.create_publisher(Twist, '/cmd_vel', COMMAND_QOS)
    goal_pose = probe.create_publisher(PoseStamped, '/goal_pose', STATE_QOS)

    def flying(condition, command=None):
        def step():
            vehicle.step(time.monotonic())
            if command is not None:
                cmd_vel.publish(command)
            return condition()
        return step

    try:
        spin_until(executor, flying(lambda: states and states[-1] == 'tracking'),
                   'the tracking state')
        assert states == ['waiting_for_heartbeat', 'streaming', 'offboard', 'arming',
                          'takeoff', 'tracking']
        position, velocity, orientation, _ = conv.odometry_to_arrays(odoms[-1])
        assert odoms[-1].header.frame_id == 'map' and odoms[-1].child_frame_id == 'base_link'
        assert position[2] > TAKEOFF_M - 0.25  # ENU z up, where the vehicle's NED z is < 0
        assert np.allclose(position, ned_to_enu(vehicle.position_ned), atol=0.2)
        assert np.allclose(orientation, [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])  # north
        east = conv.velocity_to_twist([1.0, 0.0, 0.0])
        start_ned = vehicle.position_ned.copy()
        spin_until(executor, flying(lambda: vehicle.position_ned[1] - start_ned[1] > 0.5,
                                    command=east), 'the vehicle flying east (NED +y)')
        assert abs(vehicle.position_ned[0] - start_ned[0]) < 0.05
        spin_until(executor, flying(lambda: conv.odometry_to_arrays(odoms[-1])[1][0] > 0.7),
                   'odometry moving east')
        bad = Twist()
        bad.linear.x = float('nan')
        cmd_vel.publish(bad)  # dropped with a warning, never a crash
        stopped = time.monotonic()
        spin_until(executor, flying(lambda: vehicle.setpoint_kind == 'position'),
                   'position hold setpoints after /cmd_vel stopped')
        assert time.monotonic() - stopped < 1.5
        here = conv.odometry_to_arrays(odoms[-1])[0]
        goal = PoseStamped()
        goal.header.frame_id = 'map'
        goal.pose.position.x, goal.pose.position.y, goal.pose.position.z = map(float, here)

        def at_goal():
            goal_pose.publish(goal)
            return states[-1] == 'hover'

        spin_until(executor, flying(at_goal, command=conv.velocity_to_twist(np.zeros(3))),
                   'hover at a /goal_pose')
        # shutting the node down hands the vehicle to PX4's Hold before it goes
        stepping = threading.Event()

        def step_vehicle():
            while not stepping.is_set():
                vehicle.step(time.monotonic())
                stepping.wait(0.01)

        stepper = threading.Thread(target=step_vehicle)
        stepper.start()
        try:
            node.destroy_node()
        finally:
            stepping.set()
            stepper.join()
        node = None
        assert vehicle.in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER) and vehicle.armed
    finally:
        executor.shutdown()
        probe.destroy_node()
        if node is not None:
            node.destroy_node()
        vehicle.close()


def test_statustexts_of_mixed_severity_do_not_break_an_rclpy_logger():
    """
    Check that STATUSTEXTs of mixed severity do not break an rclpy logger.

    rclpy refuses one logging call site used with two severities: the bridge has two.
    """
    from koopman_nav.mavlink import MavlinkBridge
    from koopman_nav.mavlink.protocol import mavlink
    import rclpy.logging

    bridge = MavlinkBridge(BridgeConfig(), logger=rclpy.logging.get_logger('statustext_test'),
                           connect=lambda config: None)
    bridge._target_system = 1
    packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for severity in (mavlink.MAV_SEVERITY_INFO, mavlink.MAV_SEVERITY_CRITICAL,
                     mavlink.MAV_SEVERITY_INFO):
        message = packer.statustext_encode(severity, b'hello')
        message._header = mavlink.MAVLink_header(message.id, srcSystem=1, srcComponent=1)
        bridge._handle(message, 0.0)
