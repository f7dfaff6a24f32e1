"""
The ``px4_bridge`` node: /cmd_vel to PX4 velocity setpoints over MAVLink, telemetry back.

A thin adapter of :class:`koopman_nav.mavlink.MavlinkBridge` (the protocol, the mission state
machine and the watchdog live there, without rclpy). Subscribes ``/cmd_vel`` (Twist, linear =
velocity reference in ENU ``map``) and ``/goal_pose`` (PoseStamped; the first goal is the
``goal`` parameter); publishes ``/uav/odom`` (Odometry in ``map``, child ``base_link``, from the
vehicle's LOCAL_POSITION_NED and ATTITUDE), ``/px4_bridge/state`` (String, latched: the
state machine's state) and its cycle times on ``/diagnostics``. Parameters: ``goal``,
``update_rate_hz`` and the ``bridge.*`` group of :class:`koopman_nav.mavlink.BridgeConfig`.

``/px4_bridge/failure`` (String, latched) says why the bridge ended in ``failed`` or
``link_lost``.

The bridge and its timer run on the monotonic wall clock, not the ROS clock: PX4's offboard
rules (stream rate, COM_OF_LOSS_T, heartbeats) are in real time even when ROS uses simulated
time. Message stamps use the ROS clock. With no vehicle present the node starts anyway and
waits for a heartbeat; a malformed message is dropped with a throttled warning. On shutdown
(SIGINT or SIGTERM) the node hands a flying vehicle to PX4's Hold or Land (``bridge.on_exit``)
and exits once PX4 confirmed it, so PX4 never falls into its offboard-loss failsafe.
"""

from __future__ import annotations

import logging
import signal
import sys
import time

from geometry_msgs.msg import PoseStamped, Twist
from koopman_nav import ros_conversions as conv
from koopman_nav.mavlink import BridgeConfig, BridgeState, MavlinkBridge
from koopman_nav.nodes import topics
from koopman_nav.nodes.common import CycleTimes, declare, guarded, run, WARN_PERIOD_S
from koopman_nav.nodes.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

NODE_PARAMETERS = {  # name: (default, description)
    'goal': ([20.0, 0.0, 2.0], '[m] initial goal in map (ENU); /goal_pose moves it'),
    'update_rate_hz': (50.0, '[Hz] rate of the bridge step: reads, state machine, sends'),
}
GROUPS = (('bridge', BridgeConfig),)


def console_logger(name: str) -> logging.Logger:
    """Return a plain stderr logger for after ROS shut down (the node's logger then fails)."""
    logger = logging.getLogger(f'koopman_nav.{name}.exit')
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter('[%(levelname)s] [%(created).9f] [' + name
                                               + ']: %(message)s'))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False
    return logger


class Px4BridgeNode(Node):
    """Feeds /cmd_vel and /goal_pose to the bridge; its timer steps it and publishes."""

    def __init__(self, **kwargs) -> None:
        super().__init__('px4_bridge', **kwargs)
        parameters = declare(self, NODE_PARAMETERS, [(prefix, config_type())
                                                     for prefix, config_type in GROUPS])
        rate_hz = float(parameters['update_rate_hz'])
        if not np.isfinite(rate_hz) or rate_hz <= 0.0:
            raise ValueError(f'update_rate_hz: expected a positive number, got {rate_hz}')
        self.bridge = MavlinkBridge(BridgeConfig.from_parameters(parameters, 'bridge'),
                                    logger=self.get_logger())
        self.bridge.set_goal(parameters['goal'])
        self._published_state = None
        self._exit_period_s = 1.0 / rate_hz
        self.cycle_times = CycleTimes(self)  # /diagnostics: the work of each timer step
        self.odom_pub = self.create_publisher(Odometry, topics.UAV_ODOM, STATE_QOS)
        self.state_pub = self.create_publisher(String, topics.BRIDGE_STATE, LATCHED_QOS)
        self.failure_pub = self.create_publisher(String, topics.BRIDGE_FAILURE, LATCHED_QOS)
        self.create_subscription(Twist, topics.CMD_VEL, guarded(self, self._on_cmd_vel),
                                 COMMAND_QOS)
        self.create_subscription(PoseStamped, topics.GOAL_POSE, guarded(self, self._on_goal),
                                 STATE_QOS)
        # A steady-clock timer: it keeps the stream alive even when /clock (sim time) stalls.
        self.create_timer(1.0 / rate_hz, guarded(self, self._on_timer),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._publish_state()

    def _on_cmd_vel(self, msg: Twist) -> None:
        try:
            self.bridge.set_velocity_command(conv.twist_to_velocity(msg), time.monotonic())
        except ValueError as error:
            self.get_logger().warn(f'dropped a /cmd_vel: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_goal(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        try:
            self.bridge.set_goal([p.x, p.y, p.z])
        except ValueError as error:
            self.get_logger().warn(f'ignored a /goal_pose: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_timer(self) -> None:
        with self.cycle_times.measure():
            try:
                self.bridge.update(time.monotonic())
            except Exception as error:  # noqa: BLE001 - the stream must outlive one bad step
                self.get_logger().error(f'bridge step failed: {error!r}; going on',
                                        throttle_duration_sec=WARN_PERIOD_S)
            self._publish_state()
            uav = self.bridge.take_uav_state()
            if uav is not None:
                stamp_s = self.get_clock().now().nanoseconds / conv.NANOSECONDS_PER_SECOND
                self.odom_pub.publish(conv.odometry_from_state(
                    uav.position_enu, uav.velocity_enu, uav.orientation_xyzw, stamp_s))

    def _publish_state(self) -> None:
        if self.bridge.state != self._published_state:
            self._published_state = self.bridge.state
            if self.bridge.state in (BridgeState.FAILED, BridgeState.LINK_LOST):
                self.failure_pub.publish(String(data=self.bridge.failure or ''))
            self.state_pub.publish(String(data=self.bridge.state.value))

    def hand_over(self) -> None:
        """
        Leave PX4 in the ``on_exit`` mode before the node goes.

        ROS may be down already: this needs only the MAVLink link, logs to the console, and a
        second Ctrl-C does not cut it short (it is bounded by ``exit_timeout_s``).
        """
        bridge = self.bridge
        bridge.set_logger(console_logger(self.get_name()))
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            bridge.request_exit(time.monotonic())
            deadline = time.monotonic() + bridge.config.exit_timeout_s + self._exit_period_s
            while not bridge.exit_done and time.monotonic() < deadline:
                bridge.update(time.monotonic())
                time.sleep(self._exit_period_s)
        finally:
            signal.signal(signal.SIGINT, previous)

    def destroy_node(self) -> None:
        """Hand the vehicle over, then close the MAVLink connection with the node."""
        try:
            self.hand_over()
        finally:
            self.bridge.close()
            super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the px4_bridge node until shutdown (the Jazzy idiom: init returns None)."""
    run(Px4BridgeNode, args)


if __name__ == '__main__':
    main()
