"""
The ``koopman_mpc`` node: tracks and odometry in, a velocity reference out, every Ts.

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

When it plans (``plan_on_tracks``, the default): as soon as tracks with a new stamp arrive, at
least 0.75 Ts after the stamp last planned from (a LiDAR faster than the control rate gives one
plan per Ts, not per scan), so the command follows the scan by the pipeline's processing time
and not by a timer's phase; the Ts timer plans only when no plan went out for 1.5 Ts (no fresh
tracks: the stale-input zero, or the last tracks again). With ``plan_on_tracks: false`` the timer
alone plans, every Ts, as before. The plan path and the markers are built only while someone
subscribes to them.

Latency: the first command planned from a scan's tracks records the end-to-end latency
(``latency`` on ``/diagnostics``: from the scan's stamp, as wall time, to the command's
publication; see :class:`koopman_nav.nodes.common.StampWallClock`) and the node's share of it
(``share``: from the tracks' publication); the stages of a cycle are ``stage.convert`` (the
tracks message to tracks), ``stage.prediction``, ``stage.qp`` and ``stage.publish``.
"""

from __future__ import annotations

import dataclasses
import math
import time

from geometry_msgs.msg import PoseStamped, Twist
from koopman_nav import ros_conversions as conv
from koopman_nav.mpc import MpcConfig, MpcPlanner
from koopman_nav.nodes import topics
from koopman_nav.nodes.common import (CycleTimes, declare, run, source_ns, StampWallClock, wall_ns,
                                      WARN_PERIOD_S)
from koopman_nav.nodes.qos import COMMAND_QOS, STATE_QOS
from koopman_nav.pipeline import ControlStep, PipelineConfig
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.tracking import tracks_from_rows
from koopman_nav.validation import positive
from nav_msgs.msg import Odometry, Path
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

NODE_PARAMETERS = {  # name: (default, description)
    'goal': ([20.0, 0.0, 2.0], '[m] initial goal in map; /goal_pose moves it'),
    'stale_input_s': (0.5, '[s] odometry or tracks older than this give a zero command'),
    'plan_on_tracks': (True, 'plan as soon as new tracks arrive (the Ts timer then only plans '
                       'when no plan went out for 1.5 Ts)'),
    'max_coordinate_m': (1.0e4, '[m] largest |coordinate| of an odometry position or a goal; '
                         'beyond it the input is implausible and ignored'),
    'max_speed_m_s': (50.0, '[m/s] odometry faster than this is implausible and ignored'),
}
NEW_STAMP_FRACTION = 0.75  # [Ts] tracks this much newer than the last planned-from are planned
WATCHDOG_PERIODS = 1.5  # [Ts] the timer plans when no plan went out this long
GROUPS = (('prediction', KoopmanConfig), ('mpc', MpcConfig), ('pipeline', PipelineConfig))
# Settable with `ros2 param set` while flying, validated first; every other one is read-only.
RUNTIME_PARAMETERS = ('goal', 'mpc.max_velocity_m_s', 'mpc.safety_margin_m')


class KoopmanMpcNode(Node):
    """Keeps the newest inputs; the timer converts them, runs one control step and publishes."""

    def __init__(self, **kwargs) -> None:
        super().__init__('koopman_mpc', **kwargs)
        parameters = declare(self, NODE_PARAMETERS, [(prefix, config_type())
                                                     for prefix, config_type in GROUPS],
                             runtime=RUNTIME_PARAMETERS)
        mpc = MpcConfig.from_parameters(parameters, 'mpc')
        self.control = ControlStep(mpc, KoopmanConfig.from_parameters(parameters, 'prediction'),
                                   PipelineConfig.from_parameters(parameters, 'pipeline'))
        self._v_max = np.asarray(mpc.max_velocity_m_s)
        self._stale_s = float(parameters['stale_input_s'])
        self._max_coordinate_m = positive(parameters['max_coordinate_m'], 'max_coordinate_m')
        self._max_speed_m_s = positive(parameters['max_speed_m_s'], 'max_speed_m_s')
        self.goal = np.asarray(parameters['goal'], dtype=np.float64)
        problem = self._goal_problem(self.goal)
        if problem is not None:
            raise ValueError(f'goal: {problem}')
        self._odom = None  # (position, velocity, receipt time [s])
        self._tracks = []
        self._tracks_stamp_s = None
        self._tracks_received_s = None  # node-clock time the newest tracks arrived
        self._tracks_source = None  # DDS source timestamp [ns] of the first tracks at the stamp
        self._ts = float(mpc.ts)
        self._plan_on_tracks = bool(parameters['plan_on_tracks'])
        self._planned_stamp_s = None  # the tracks stamp of the newest plan
        self._reported_stamp_s = None  # the newest stamp whose latency was recorded
        self._planned_at_s = None  # node-clock time of the newest plan
        self.stamp_clock = StampWallClock(self)
        self.cmd_pub = self.create_publisher(Twist, topics.CMD_VEL, COMMAND_QOS)
        self.plan_pub = self.create_publisher(Path, topics.PLAN, STATE_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, topics.PLAN_MARKERS, STATE_QOS)
        self.create_subscription(PointCloud2, topics.TRACKS, self._on_tracks, STATE_QOS)
        self.create_subscription(Odometry, topics.UAV_ODOM, self._on_odom, STATE_QOS)
        self.create_subscription(PoseStamped, topics.GOAL_POSE, self._on_goal, STATE_QOS)
        self.create_timer(mpc.ts, self._on_timer)
        self.cycle_times = CycleTimes(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        predictor = self.control.predictors.pipeline.predictor
        self.get_logger().info(
            f'predictor {predictor}, QP backend {mpc.backend}, Ts {mpc.ts} s, horizon '
            f'{mpc.horizon_steps} steps, goal {self.goal.tolist()} m')

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """
        Validate and apply a runtime change of the goal, the speed bound or the margin.

        A refusal says why (ros2 param set prints it).
        """
        goal = self.goal
        changes = {}
        for parameter in parameters:
            name, value = parameter.name, parameter.value
            if name not in RUNTIME_PARAMETERS:
                return SetParametersResult(successful=False, reason=(
                    f'{name} is read-only; settable at run time: {", ".join(RUNTIME_PARAMETERS)}'))
            if name == 'goal':
                goal = np.asarray(value, dtype=float) if value is not None else None
                problem = self._goal_problem(goal)
                if problem is not None:
                    return SetParametersResult(successful=False, reason=f'goal: {problem}')
            else:
                field = name.split('.', 1)[1]
                changes[field] = tuple(value) if isinstance(value, (list, tuple)) else value
        if changes:
            try:
                planner = MpcPlanner(dataclasses.replace(self.control.config, **changes))
            except (TypeError, ValueError) as error:
                return SetParametersResult(successful=False, reason=str(error))
            self.control.planner = planner
            self._v_max = np.asarray(planner.config.max_velocity_m_s)
        self.goal = goal
        self.get_logger().info(f'set at run time: {", ".join(p.name for p in parameters)}')
        return SetParametersResult(successful=True)

    def _goal_problem(self, goal: np.ndarray | None) -> str | None:
        """Say what is wrong with a goal (3,) [m], or None when it is usable."""
        if goal is None or goal.shape != (3,) or not np.all(np.isfinite(goal)):
            return f'expected 3 finite numbers [m], got {goal!r}'
        if np.max(np.abs(goal)) > self._max_coordinate_m:
            return (f'{goal.tolist()} is farther than max_coordinate_m '
                    f'({self._max_coordinate_m:g} m) on an axis')
        return None

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Odometry) -> None:
        position, velocity, _, _ = conv.odometry_to_arrays(msg)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            reason = 'non-finite'
        elif np.max(np.abs(position)) > self._max_coordinate_m:
            reason = ('implausible (a coordinate beyond max_coordinate_m, '
                      f'{self._max_coordinate_m:g} m)')
        elif np.linalg.norm(velocity) > self._max_speed_m_s:
            reason = f'implausible (faster than max_speed_m_s, {self._max_speed_m_s:g} m/s)'
        else:
            self._odom = (position, velocity, self._now_s())
            return
        # The previous odometry then goes stale (stale_input_s): a zero command, not garbage.
        self.get_logger().warn(f'dropped {reason} odometry', throttle_duration_sec=WARN_PERIOD_S)

    def _on_tracks(self, msg: PointCloud2, info) -> None:  # two arguments: the info too
        start, cpu = time.perf_counter(), time.thread_time()
        try:
            stamp_s = conv.stamp_to_seconds(msg.header.stamp)
            rows = conv.cloud_to_array(msg, conv.TRACK_FIELDS, np.float64)
            self._tracks = tracks_from_rows(rows, stamp_s)
        except ValueError as error:
            self.get_logger().warn(f'skipped malformed tracks: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)
            return
        if stamp_s != self._tracks_stamp_s:
            self._tracks_source = source_ns(info)
        self._tracks_stamp_s = stamp_s
        self._tracks_received_s = self._now_s()
        converted = time.perf_counter()
        self.cycle_times.record('stage.convert', converted - start)
        if self._plan_on_tracks and (self._planned_stamp_s is None or stamp_s
                                     - self._planned_stamp_s >= NEW_STAMP_FRACTION * self._ts):
            self._control()
            self.cycle_times.add_cycle(time.perf_counter() - start, time.thread_time() - cpu)

    def _on_goal(self, msg: PoseStamped) -> None:
        goal = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
        problem = self._goal_problem(goal)
        if problem is None:
            self.goal = goal
        else:
            self.get_logger().warn(f'ignored a goal on goal_pose: {problem}',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_timer(self) -> None:
        now_s = self._now_s()
        if (self._plan_on_tracks and self._planned_at_s is not None
                and now_s - self._planned_at_s < WATCHDOG_PERIODS * self._ts):
            return  # the tracks drive the plans
        with self.cycle_times.measure():
            self._control()
        if self._plan_on_tracks:
            # This plan stands for the tracks up to now: tracks of a scan taken by now (in
            # lockstep, the period's own, on their way) plan no second command in this period.
            self._planned_stamp_s = max(now_s, self._planned_stamp_s or -math.inf)

    def _control(self) -> None:
        now_s = self._now_s()
        stale = [name for name, received in (('odometry', self._odom and self._odom[2]),
                                             ('tracks', self._tracks_received_s))
                 if received is None or now_s - received > self._stale_s]
        if stale:
            self.get_logger().warn(f"no fresh {' or '.join(stale)}: commanding zero velocity",
                                   throttle_duration_sec=WARN_PERIOD_S)
            self.cmd_pub.publish(conv.velocity_to_twist(np.zeros(3)))
            self.control.planner.reset()  # the command in force is not the last plan's
            self._planned_at_s = now_s
            return
        position, velocity, _ = self._odom
        t = self._tracks_stamp_s if self._tracks_stamp_s is not None else 0.0
        try:
            output = self.control.step(t, position, velocity, self.goal, self._tracks)
        except Exception as error:  # noqa: BLE001 - a planner bug must not stop the commands
            self.get_logger().error(f'the control step raised {error!r}: commanding zero '
                                    f'velocity (a hold)', throttle_duration_sec=WARN_PERIOD_S)
            self.cmd_pub.publish(conv.velocity_to_twist(np.zeros(3)))
            self.control.planner.reset()
            self._planned_at_s = now_s
            return
        start = time.perf_counter()
        command = output.command
        if not np.all(np.isfinite(command)):  # the planner guarantees it; the node re-checks
            command = np.zeros(3)
        if output.plan.fallback:
            self.get_logger().warn(f'plan fallback: {output.plan.status}',
                                   throttle_duration_sec=WARN_PERIOD_S)
        self.cmd_pub.publish(conv.velocity_to_twist(np.clip(command, -self._v_max, self._v_max)))
        published = wall_ns()
        self._planned_at_s = now_s
        self._planned_stamp_s = self._tracks_stamp_s
        record = self.cycle_times.record
        for stage, seconds in output.stage_times_s.items():
            record(f'stage.{stage}', seconds)
        if self._tracks_stamp_s is not None and self._reported_stamp_s != self._tracks_stamp_s:
            self._reported_stamp_s = self._tracks_stamp_s  # the first command from this scan
            if self._tracks_source is not None:
                record('share', (published - self._tracks_source) * 1e-9)
            self.stamp_clock.when_known(
                int(round(self._tracks_stamp_s * 1e9)),
                lambda scan_wall: record('latency', (published - scan_wall) * 1e-9))
        stamp_s = self._now_s()
        if self.plan_pub.get_subscription_count() > 0:  # RViz (or a recorder) listens
            self.plan_pub.publish(conv.positions_to_path(output.plan.states[:, :3], 'map',
                                                         stamp_s))
        if self.markers_pub.get_subscription_count() > 0:
            self.markers_pub.publish(conv.control_output_to_markers(output, 'map', stamp_s))
        record('stage.publish', time.perf_counter() - start)


def main(args: list[str] | None = None) -> None:
    """Run the koopman_mpc node until shutdown (the Jazzy idiom: init returns None)."""
    run(KoopmanMpcNode, args)


if __name__ == '__main__':
    main()
