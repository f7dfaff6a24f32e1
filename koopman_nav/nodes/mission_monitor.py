"""
The launcher's monitor: an rclpy node, in a context of its own, that watches the mission.

It follows the mission status, the bridge's state and every node's diagnostics and, with
``--record FILE.jsonl``, writes the record (:mod:`koopman_nav.launch` runs it).
"""

from __future__ import annotations

import json
import math
from typing import TextIO

from koopman_nav.nodes import topics
from koopman_nav.nodes.topics import PREDICTIONS_NAMESPACE
from koopman_nav.sim import MissionStatus
import numpy as np


class MissionMonitor:
    """An rclpy node in the launcher: the mission status, cycle times and the record."""

    def __init__(self, record: TextIO | None, namespace: str = '') -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist
        from koopman_nav import ros_conversions
        from koopman_nav.nodes.common import guarded
        from koopman_nav.nodes.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String
        from visualization_msgs.msg import MarkerArray

        self._conv = ros_conversions  # imported here: the launcher's pure parts need no messages
        self._context = Context()
        rclpy.init(args=[], context=self._context)
        self.node = rclpy.create_node('koopman_nav_launch', namespace=namespace or None,
                                      context=self._context)
        self.executor = SingleThreadedExecutor(context=self._context)
        self.executor.add_node(self.node)
        self.status: MissionStatus | None = None
        self.bridge_state: str | None = None
        self.bridge_failure = ''
        self.cycle_ms: dict[str, dict[str, float]] = {}
        self.timings_ms: dict[str, dict[str, dict[str, float]]] = {}
        self._record = record
        self._record_closed = False
        self._command = None
        self._truth = None
        self._predictions: list[list[float]] = []
        node = self.node
        node.create_subscription(String, topics.SIM_MISSION, guarded(node, self._on_mission),
                                 LATCHED_QOS)
        node.create_subscription(String, topics.BRIDGE_STATE,
                                 guarded(node, self._on_bridge_state), LATCHED_QOS)
        node.create_subscription(String, topics.BRIDGE_FAILURE,
                                 guarded(node, self._on_bridge_failure), LATCHED_QOS)
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                 guarded(node, self._on_diagnostics), STATE_QOS)
        if record is not None:
            node.create_subscription(Twist, topics.CMD_VEL, guarded(node, self._on_command),
                                     COMMAND_QOS)
            node.create_subscription(PointCloud2, topics.SIM_OBSTACLES,
                                     guarded(node, self._on_truth), STATE_QOS)
            node.create_subscription(MarkerArray, topics.PLAN_MARKERS,
                                     guarded(node, self._on_markers), STATE_QOS)

    def _on_mission(self, msg) -> None:
        try:
            self.status = self._conv.mission_from_msg(msg)
        except ValueError as error:
            self.node.get_logger().warn(str(error))
            return
        if self._record is not None and not self._record_closed:
            status = self.status
            self._record_closed = status.finished  # the record ends with the outcome
            self._record.write(json.dumps({
                'time_s': status.time_s, 'outcome': status.outcome,
                'stamp_s': self.node.get_clock().now().nanoseconds * 1e-9,
                'bridge_state': self.bridge_state,
                'position': status.position.tolist(),
                'distance_to_goal_m': status.distance_to_goal_m,
                'clearance_m': status.clearance_m if math.isfinite(status.clearance_m) else None,
                'collisions': status.collisions, 'command': self._command,
                'obstacles': self._truth, 'predictions': self._predictions}) + '\n')

    def _on_bridge_state(self, msg) -> None:
        self.bridge_state = msg.data

    def _on_bridge_failure(self, msg) -> None:
        self.bridge_failure = msg.data

    def _on_diagnostics(self, msg) -> None:
        self.cycle_ms.update(self._conv.cycle_times_from_diagnostics(msg))
        self.timings_ms.update(self._conv.series_from_diagnostics(msg))

    def _on_command(self, msg) -> None:
        self._command = [msg.linear.x, msg.linear.y, msg.linear.z]

    def _on_truth(self, msg) -> None:
        try:
            values = self._conv.cloud_to_array(msg, self._conv.OBSTACLE_FIELDS).astype(
                np.float64)
        except ValueError:
            return
        self._truth = values[:, :4].tolist()  # x y z radius

    def _on_markers(self, msg) -> None:
        self._predictions = [[[p.x, p.y, p.z] for p in marker.points]
                             for marker in msg.markers if marker.ns == PREDICTIONS_NAMESPACE]

    def spin_once(self, timeout_s: float) -> None:
        """Handle the messages that arrived, waiting at most ``timeout_s``."""
        self.executor.spin_once(timeout_sec=timeout_s)

    def close(self) -> None:
        """Destroy the node and shut this context down."""
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)
