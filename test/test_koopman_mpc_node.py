"""The koopman_mpc node in-process: odometry and tracks in, a bounded velocity reference out."""

from pathlib import Path

from geometry_msgs.msg import Twist
from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.koopman_mpc_node import GROUPS, KoopmanMpcNode, NODE_PARAMETERS
from koopman_nav.nodes.qos import COMMAND_QOS, STATE_QOS
from koopman_nav.parameters import read_node_parameters
from koopman_nav.tracking import tracks_from_rows
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from ros_helpers import spin_until
from sensor_msgs.msg import PointCloud2

pytestmark = pytest.mark.graph
CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'koopman_nav.yaml'
TS = 0.2


def _track_rows(track_id, positions, radius, stamp_s):
    ages = TS * np.arange(len(positions) - 1, -1, -1)
    return np.column_stack([np.full(len(positions), track_id), ages, positions,
                            np.full(len(positions), radius)])


def test_tracks_from_rows_rebuilds_each_track():
    first = np.column_stack([np.linspace(0.0, 1.0, 5), np.zeros(5), np.ones(5)])
    rows = np.vstack([_track_rows(4, first, 0.5, 10.0), _track_rows(9, first[:2] + 3.0, 0.3,
                                                                    10.0)])
    tracks = tracks_from_rows(rows, 10.0)
    assert [t.track_id for t in tracks] == [4, 9]
    assert np.allclose(tracks[0].times_s, 10.0 - TS * np.arange(4, -1, -1))
    assert np.allclose(tracks[0].positions, first) and tracks[0].radius == 0.5
    assert np.allclose(tracks[0].velocity, [0.25 / TS, 0.0, 0.0])
    assert tracks[1].confirmed and tracks[1].hits == 2
    with pytest.raises(ValueError, match='shape'):
        tracks_from_rows(np.zeros((3, 5)), 0.0)
    with pytest.raises(ValueError, match='finite'):
        tracks_from_rows(np.full((1, 6), np.nan), 0.0)


def test_node_parameters_equal_the_parameter_file():
    from dataclasses import fields
    parameters = read_node_parameters(CONFIG, 'koopman_mpc')
    declared = set(NODE_PARAMETERS) | {f'{prefix}.{f.name}' for prefix, config_type in GROUPS
                                       for f in fields(config_type)}
    assert set(parameters) == declared
    assert parameters['goal'] == NODE_PARAMETERS['goal'][0]


def test_commands_toward_the_goal_around_a_track_and_zero_without_fresh_inputs(context):
    node = KoopmanMpcNode(context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    commands, plans = [], []
    probe.create_subscription(Twist, '/cmd_vel', commands.append, COMMAND_QOS)
    probe.create_subscription(PathMsg, '/koopman_mpc/plan', plans.append, STATE_QOS)
    odom = probe.create_publisher(Odometry, '/uav/odom', STATE_QOS)
    tracks = probe.create_publisher(PointCloud2, '/obstacles/tracks', STATE_QOS)
    v_max = np.asarray(node.control.config.max_velocity_m_s)
    try:
        spin_until(executor, lambda: (odom.get_subscription_count() > 0
                                      and tracks.get_subscription_count() > 0 and commands),
                   'a first command')
        assert np.allclose(conv.twist_to_velocity(commands[-1]), 0.0)  # no odometry yet
        obstacle = np.tile([4.0, 0.0, 2.0], (40, 1))  # a still obstacle on the way
        rows = _track_rows(1, obstacle, 0.5, 8.0)
        count = len(plans)

        def planned():
            odom.publish(conv.odometry_from_state([0.0, 0.0, 2.0], np.zeros(3),
                                                  [0.0, 0.0, 0.0, 1.0], 8.0))
            tracks.publish(conv.array_to_cloud(rows, conv.TRACK_FIELDS, 'map', 8.0))
            return len(plans) > count + 2

        first = len(commands)
        spin_until(executor, planned, 'plans with odometry and a track')
        # the commands planned (a loaded machine may also give a stale-input zero between)
        planned_commands = [conv.twist_to_velocity(c) for c in commands[first:]]
        assert all(np.all(np.isfinite(c)) and np.all(np.abs(c) <= v_max + 1e-9)
                   for c in planned_commands)
        moving = max(planned_commands, key=lambda c: c[0])
        # Odometry keeps coming, the tracks stop: zero commands once they are stale.
        stopped = len(commands)

        def zero_without_tracks():
            odom.publish(conv.odometry_from_state([0.0, 0.0, 2.0], np.zeros(3),
                                                  [0.0, 0.0, 0.0, 1.0], 9.0))
            return (len(commands) > stopped
                    and np.allclose(conv.twist_to_velocity(commands[-1]), 0.0))

        spin_until(executor, zero_without_tracks, 'a zero command on stale tracks')
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()
    command = moving
    assert np.all(np.isfinite(command)) and np.all(np.abs(command) <= v_max + 1e-9)
    assert command[0] > 0.1  # toward the goal at x = 20 m
    positions = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                          for p in plans[-1].poses])
    clearance = np.linalg.norm(positions - [4.0, 0.0, 2.0], axis=1) - 0.5
    assert plans[-1].header.frame_id == 'map' and clearance.min() > 0.0


def test_goal_speed_and_margin_are_settable_at_run_time_and_validated(context):
    """
    Check ros2 param set of the goal, mpc.max_velocity_m_s and mpc.safety_margin_m.

    They are applied after validation; a bad value and a read-only parameter are refused with the
    reason.
    """
    from rclpy.parameter import Parameter

    node = KoopmanMpcNode(context=context)
    try:
        result = node.set_parameters([Parameter('goal', value=[5.0, 1.0, 2.5])])[0]
        assert result.successful and node.goal.tolist() == [5.0, 1.0, 2.5]
        result = node.set_parameters([Parameter('mpc.safety_margin_m', value=0.5),
                                      Parameter('mpc.max_velocity_m_s',
                                                value=[1.0, 1.0, 0.5])])
        assert all(r.successful for r in result)
        assert node.control.config.safety_margin_m == 0.5
        assert node.control.config.max_velocity_m_s == (1.0, 1.0, 0.5)
        refused = node.set_parameters([Parameter('mpc.safety_margin_m', value=-1.0)])[0]
        assert not refused.successful and 'safety_margin_m' in refused.reason
        assert node.control.config.safety_margin_m == 0.5  # unchanged
        refused = node.set_parameters([Parameter('goal', value=[1.0, float('nan'), 2.0])])[0]
        assert not refused.successful and 'goal' in refused.reason
        refused = node.set_parameters([Parameter('mpc.horizon_steps', value=10)])[0]
        assert not refused.successful and 'read-only' in refused.reason.lower()
    finally:
        node.destroy_node()
