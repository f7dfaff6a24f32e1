"""The ``koopman_mpc`` node: tracks and odometry in, a velocity reference out, every Ts.

Subscribes ``/obstacles/tracks`` (PointCloud2 id age_s x y z radius, the tracker's smoothed
histories), ``/uav/odom`` (Odometry in ``map``) and ``/goal_pose`` (PoseStamped; the first goal
is the ``goal`` parameter). Every Ts a timer runs :class:`koopman_nav.pipeline.ControlStep`
(one Koopman predictor per track id, refitted every T_kappa; the MPC of Section IV) and
publishes ``/cmd_vel`` (Twist, linear = velocity reference in ``map``), ``/koopman_mpc/plan``
(Path of the planned positions) and ``/koopman_mpc/markers`` (each obstacle's predicted path
and the constraint plane the QP keeps for it at the first planned step).
Odometry or tracks older than ``stale_input_s`` (by their arrival; the tracker publishes every Ts,
also when it tracks nothing) give a zero command and a throttled warning: the planner never flies
blind. The command is always finite and within the planner's velocity bound.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from koopman_nav import ros_conversions as conv
from koopman_nav.mpc import MpcConfig
from koopman_nav.mpc.polytope import select_normals
from koopman_nav.nodes.common import CycleTimes, declare, run, WARN_PERIOD_S
from koopman_nav.nodes.qos import COMMAND_QOS, STATE_QOS
from koopman_nav.pipeline import ControlStep, PipelineConfig
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.tracking import tracks_from_rows

NODE_PARAMETERS = {  # name: (default, description)
    'goal': ([20.0, 0.0, 2.0], '[m] initial goal in map; /goal_pose moves it'),
    'stale_input_s': (0.5, '[s] odometry or tracks older than this give a zero command'),
}
GROUPS = (('prediction', KoopmanConfig), ('mpc', MpcConfig), ('pipeline', PipelineConfig))


class KoopmanMpcNode(Node):
    """Keeps the newest inputs; the timer converts them, runs one control step and publishes."""

    def __init__(self, **kwargs) -> None:
        super().__init__('koopman_mpc', **kwargs)
        parameters = declare(self, NODE_PARAMETERS, [(prefix, config_type())
                                                     for prefix, config_type in GROUPS])
        mpc = MpcConfig.from_parameters(parameters, 'mpc')
        self.control = ControlStep(mpc, KoopmanConfig.from_parameters(parameters, 'prediction'),
                                   PipelineConfig.from_parameters(parameters, 'pipeline'))
        self._v_max = np.asarray(mpc.max_velocity_m_s)
        self._stale_s = float(parameters['stale_input_s'])
        self.goal = np.asarray(parameters['goal'], dtype=np.float64)
        self._odom = None  # (position, velocity, receipt time [s])
        self._tracks = []
        self._tracks_stamp_s = None
        self._tracks_received_s = None  # node-clock time the newest tracks arrived
        self.cmd_pub = self.create_publisher(Twist, '/cmd_vel', COMMAND_QOS)
        self.plan_pub = self.create_publisher(Path, '/koopman_mpc/plan', STATE_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, '/koopman_mpc/markers', STATE_QOS)
        self.create_subscription(PointCloud2, '/obstacles/tracks', self._on_tracks, STATE_QOS)
        self.create_subscription(Odometry, '/uav/odom', self._on_odom, STATE_QOS)
        self.create_subscription(PoseStamped, '/goal_pose', self._on_goal, STATE_QOS)
        self.create_timer(mpc.ts, self._on_timer)
        self.cycle_times = CycleTimes(self)

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Odometry) -> None:
        position, velocity, _, _ = conv.odometry_to_arrays(msg)
        if np.all(np.isfinite(position)) and np.all(np.isfinite(velocity)):
            self._odom = (position, velocity, self._now_s())
        else:
            self.get_logger().warn('dropped non-finite odometry',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_tracks(self, msg: PointCloud2) -> None:
        try:
            stamp_s = conv.stamp_to_seconds(msg.header.stamp)
            rows = conv.cloud_to_array(msg, conv.TRACK_FIELDS).astype(np.float64)
            self._tracks = tracks_from_rows(rows, stamp_s)
            self._tracks_stamp_s = stamp_s
            self._tracks_received_s = self._now_s()
        except ValueError as error:
            self.get_logger().warn(f'skipped malformed tracks: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_goal(self, msg: PoseStamped) -> None:
        goal = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
        if np.all(np.isfinite(goal)):
            self.goal = goal
        else:
            self.get_logger().warn('ignored a non-finite goal',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_timer(self) -> None:
        with self.cycle_times.measure():
            self._control()

    def _control(self) -> None:
        now_s = self._now_s()
        stale = [name for name, received in (('odometry', self._odom and self._odom[2]),
                                             ('tracks', self._tracks_received_s))
                 if received is None or now_s - received > self._stale_s]
        if stale:
            self.get_logger().warn(f"no fresh {' or '.join(stale)}: commanding zero velocity",
                                   throttle_duration_sec=WARN_PERIOD_S)
            self.cmd_pub.publish(conv.velocity_to_twist(np.zeros(3)))
            return
        position, velocity, _ = self._odom
        t = self._tracks_stamp_s if self._tracks_stamp_s is not None else 0.0
        output = self.control.step(t, position, velocity, self.goal, self._tracks)
        command = output.command
        if not np.all(np.isfinite(command)):  # the planner guarantees it; the node re-checks
            command = np.zeros(3)
        self.cmd_pub.publish(conv.velocity_to_twist(np.clip(command, -self._v_max, self._v_max)))
        stamp_s = self._now_s()
        self.plan_pub.publish(conv.positions_to_path(output.plan.states[:, :3], 'map', stamp_s))
        self.markers_pub.publish(self._markers(position, output.predictions, stamp_s))

    def _markers(self, position: np.ndarray, predictions, stamp_s: float):
        """Predicted paths and, per obstacle, the half-space the QP keeps at the first step."""
        paths = [prediction.positions for prediction in predictions]
        if not paths:
            return conv.plan_to_markers([], np.zeros((0, 3)), np.zeros((0, 3)), 'map', stamp_s)
        config = self.control.config
        centres = np.array([path[1] for path in paths])  # mu = 1: the first planned step
        normals = select_normals(position, centres, config.polytope)
        distances = np.array([config.uav_radius_m + prediction.radius + config.safety_margin_m
                              for prediction in predictions])
        return conv.plan_to_markers(paths, centres + normals * distances[:, None], normals,
                                    'map', stamp_s)


def main(args: list[str] | None = None) -> None:
    """Run the koopman_mpc node until shutdown (the Jazzy idiom: init returns None)."""
    run(KoopmanMpcNode, args)


if __name__ == '__main__':
    main()
