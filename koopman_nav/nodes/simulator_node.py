"""
The ``simulator`` node: the koopman_nav.sim World behind ROS 2 topics (stands in for Gazebo).

Publishes ``/lidar/points`` (PointCloud2 x y z, frame ``lidar``, at the LiDAR rate),
``/uav/odom`` (Odometry, ``map`` -> ``base_link``), ``/sim/obstacles`` (ground truth, fields
x y z radius vx vy vz, frame ``map``), ``/sim/mission`` (std_msgs/String, one JSON object:
time, outcome 'flying' | 'goal_reached' | 'collision' | 'time_limit', distance to the goal,
clearance; see :func:`koopman_nav.ros_conversions.mission_to_msg`) with every scan, and
``/clock`` when use_sim_time is set, and ``/tf`` (map -> base_link -> lidar, with the odometry)
where tf2_ros is installed; subscribes ``/cmd_vel`` (Twist, linear = velocity reference
in ``map``). A command older than ``stale_command_s`` makes the UAV hold position. Free-running,
the world advances on a steady wall timer at ``real_time_factor``; in lockstep it advances one
control period (the scenario's ts) once a new command arrived, or after ``lockstep_timeout_s``
of wall time.

With ``vehicle: external`` another node flies the UAV (px4_bridge with PX4 SITL or a real
PX4): the simulator then subscribes ``/uav/odom`` instead of publishing it, puts the UAV where
the vehicle reports it, and keeps the obstacles, the LiDAR and the mission bookkeeping; it
free-runs in real time (lockstep needs a simulated vehicle) and ignores ``/cmd_vel``. The world
(the obstacles' clock) starts when ``/px4_bridge/state`` reports ``external_start_state``
(default 'tracking': the vehicle has taken off and follows /cmd_vel). When the vehicle's
odometry stops for ``vehicle_timeout_s``, or the bridge reports ``link_lost``, the mission ends
as 'vehicle_lost' and the world stops: a frozen UAV is never scored into a collision.

One clock: every stamp (scans, odometry, truth, /tf) is the ROS time of the world's instant.
Free-running, the world follows the steady clock from the moment it starts (it catches up
in physics steps, at most ``max_catch_up_s`` per tick), and the stamps' epoch is set then, so
a world started seconds after launch stamps its scans as the odometry of that time. Under
use_sim_time the stamps are the world's time, published on ``/clock``. The first final
outcome of ``/sim/mission`` is latched (transient local) and never changes afterwards.
"""

from __future__ import annotations

from dataclasses import fields, replace
import math
from pathlib import Path

from geometry_msgs.msg import Twist
from koopman_nav import ros_conversions as conv
from koopman_nav.extrinsics import SensorMount
from koopman_nav.nodes import topics
from koopman_nav.nodes.common import CycleTimes, declare, guarded, run, WARN_PERIOD_S
from koopman_nav.nodes.qos import CLOCK_QOS, COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, STATE_QOS
from koopman_nav.sim import LidarSpec, load_scenario, UavSimConfig, World
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

DEFAULT_SCENARIO = 'paper_three_movers.yaml'
NODE_PARAMETERS = {  # name: (default, description)
    'scenario': ('', 'scenario YAML path; empty = the installed paper_three_movers.yaml'),
    'seed': (-1, 'seed of every random stream; -1 = the scenario seed'),
    'real_time_factor': (1.0, 'simulated seconds per wall-clock second (free-running)'),
    'lockstep': (False, 'advance one control period only once its command arrived'),
    'lockstep_timeout_s': (1.0, '[s] wall time a lockstep period waits for its command'),
    'stale_command_s': (0.5, '[s] older commands make the UAV hold position'),
    'odom_rate_hz': (50.0, '[Hz] /uav/odom rate in simulated time'),
    'physics_step_s': (0.01, '[s] world step of the simulation loop'),
    'vehicle': ('sim', "'sim' (the simulated UAV) or 'external' (the UAV from /uav/odom)"),
    'wait_for_graph': (True, 'the world starts once the pipeline nodes are up'),
    'start_timeout_s': (30.0, '[s] wall time the world waits for them at most'),
    'settle_s': (2.0, '[s] wall time the world waits after they are up'),
    'publish_tf': (True, 'broadcast map -> base_link -> lidar when tf2_ros is installed'),
    'external_start_state': ('tracking', 'external vehicle: the world starts when '
                             "/px4_bridge/state says this ('' = at once)"),
    'vehicle_timeout_s': (1.0, '[s] external vehicle: no /uav/odom this long ends the '
                          "mission as 'vehicle_lost'"),
    'max_catch_up_s': (0.5, '[s] free-running: most simulated time one tick catches up'),
    'exit_on_mission_end': (False, 'exit once the final outcome is out (a launch that waits '
                            'on this node then shuts down)'),
    'exit_delay_s': (1.0, '[s] wall time the final outcome stays latched before that exit'),
}
VEHICLE_LOST_STATES = ('link_lost',)  # /px4_bridge/state values that end the mission
# The world starts once these topics have a publisher and a subscriber, and /lidar/points a
# matched subscriber, then waits settle_s more.
# Why: docs/design/nodes.md, "The simulator waits for the pipeline".
LOCKSTEP_GRAPH_TOPICS = (topics.DETECTIONS, topics.TRACKS, topics.CMD_VEL)
VEHICLES = ('sim', 'external')


def transform_broadcaster(node: Node, static: bool = False):
    """
    Return a tf2_ros TransformBroadcaster (or StaticTransformBroadcaster), or None.

    None where tf2_ros is missing: rclpy from PyPI has no tf2; every real Jazzy install has
    it, and RViz needs the transforms.
    """
    try:
        from tf2_ros import StaticTransformBroadcaster, TransformBroadcaster
    except ImportError:
        return None
    return (StaticTransformBroadcaster if static else TransformBroadcaster)(node)


def default_scenario_path() -> Path:
    """Return the installed scenario (ament index), else the one in this checkout's config/."""
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('koopman_nav'))
    except (ImportError, LookupError, OSError, ValueError):
        share = Path(__file__).resolve().parents[2]
    return share / 'config' / 'scenarios' / DEFAULT_SCENARIO


class SimulatorNode(Node):
    """Runs a World and publishes its sensors; the callbacks convert, step and publish."""

    def __init__(self, **kwargs) -> None:
        super().__init__('simulator', **kwargs)
        p = declare(self, NODE_PARAMETERS, [('uav', UavSimConfig()), ('lidar', LidarSpec()),
                                            ('lidar_mount', SensorMount())])
        uav = UavSimConfig(**{f.name: type(f.default)(p[f'uav.{f.name}'])
                              for f in fields(UavSimConfig)})
        lidar = LidarSpec(**{f.name: (tuple(p[f'lidar.{f.name}'])
                                      if isinstance(f.default, tuple)
                                      else type(f.default)(p[f'lidar.{f.name}']))
                             for f in fields(LidarSpec)})
        path = p['scenario'] or str(default_scenario_path())
        self.scenario = load_scenario(path, lidar_defaults=lidar)
        seed = None if p['seed'] < 0 else p['seed']
        self.lidar_mount = SensorMount.from_parameters(p)
        self.world = World(self.scenario, seed=seed, uav_config=uav, lidar_mount=self.lidar_mount)
        if p['vehicle'] not in VEHICLES:
            raise ValueError(f"vehicle: expected one of {VEHICLES}, got {p['vehicle']!r}")
        self._external = p['vehicle'] == 'external'
        if self._external and p['lockstep']:
            self.get_logger().warn('lockstep needs the simulated vehicle: free-running instead')
            p['lockstep'] = False
        if self._external and p['real_time_factor'] != 1.0:
            self.get_logger().warn('an external vehicle flies in real time: '
                                   'real_time_factor 1')
            p['real_time_factor'] = 1.0
        self._p = p
        self._vehicle_state = None  # (position, velocity, orientation) from /uav/odom
        self._vehicle_odom_s = None  # steady time of the newest /uav/odom
        self._vehicle_lost: str | None = None
        self._final_status = None  # the first final mission status, latched
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._epoch_s = 0.0  # ROS time of the world's t = 0 (set when the world starts)
        self._world_started_s = None  # steady time the world started (free-running)
        self._command = None
        self._command_time_s = -math.inf  # simulated time the last command arrived
        self._fresh_command = False
        self._period_start = None
        self._graph_ready = not p['wait_for_graph']
        self._created_s = None
        self._up_since_s = None
        self._next_odom_s = 0.0
        self._next_scan_s = 0.0
        self.lidar_pub = self.create_publisher(PointCloud2, topics.LIDAR_POINTS, SENSOR_QOS)
        self.odom_pub = (None if self._external
                         else self.create_publisher(Odometry, topics.UAV_ODOM, STATE_QOS))
        self.truth_pub = self.create_publisher(PointCloud2, topics.SIM_OBSTACLES, STATE_QOS)
        self.mission_pub = self.create_publisher(String, topics.SIM_MISSION, LATCHED_QOS)
        self.clock_pub = (self.create_publisher(ClockMsg, topics.CLOCK, CLOCK_QOS)
                          if self._use_sim_time else None)
        self._vehicle_ready = not (self._external and p['external_start_state'])
        if self._external:
            self.create_subscription(Odometry, topics.UAV_ODOM,
                                     guarded(self, self._on_vehicle_odom), STATE_QOS)
            self.create_subscription(String, topics.BRIDGE_STATE,
                                     guarded(self, self._on_vehicle_state),
                                     LATCHED_QOS)
        else:
            self.create_subscription(Twist, topics.CMD_VEL, guarded(self, self._on_cmd_vel),
                                     COMMAND_QOS)
        self.cycle_times = CycleTimes(self)
        self.tf_broadcaster = transform_broadcaster(self) if p['publish_tf'] else None
        if p['publish_tf'] and self.tf_broadcaster is None:
            self.get_logger().info('tf2_ros is not installed: no /tf (RViz needs it)')
        static = transform_broadcaster(self, static=True) if p['publish_tf'] else None
        if static is not None:  # base_link -> lidar: the mount, once, latched
            static.sendTransform(conv.transform_from_pose(
                self.lidar_mount.translation_m, self.lidar_mount.quaternion_xyzw(), 0.0,
                'base_link', 'lidar'))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        period_s = p['physics_step_s'] / (1.0 if p['lockstep'] else p['real_time_factor'])
        self.create_timer(period_s, guarded(self, self._on_tick), clock=self._steady)
        self.get_logger().info(f'simulating {self.scenario.name} ({path}), seed '
                               f'{self.world.seed}, lockstep {p["lockstep"]}, vehicle '
                               f'{p["vehicle"]}')

    def _pipeline_is_up(self) -> bool:
        return (self.lidar_pub.get_subscription_count() > 0
                and all(self.count_subscribers(topic) > 0 and self.count_publishers(topic) > 0
                        for topic in LOCKSTEP_GRAPH_TOPICS))

    def _on_vehicle_state(self, msg: String) -> None:
        if not self._vehicle_ready and msg.data == self._p['external_start_state']:
            self._vehicle_ready = True
            self.get_logger().info(f'the vehicle is {msg.data}')
        if msg.data in VEHICLE_LOST_STATES and self._vehicle_lost is None:
            self._lose_vehicle(f'px4_bridge reports {msg.data}')

    def _lose_vehicle(self, reason: str) -> None:
        self._vehicle_lost = reason
        self.get_logger().error(f'vehicle lost ({reason}): the mission ends, the world stops')
        self._publish_mission()

    def _on_vehicle_odom(self, msg: Odometry) -> None:
        position, velocity, orientation, _ = conv.odometry_to_arrays(msg)
        if all(np.all(np.isfinite(v)) for v in (position, velocity, orientation)):
            self._vehicle_state = (position, velocity, orientation)
            self._vehicle_odom_s = self._steady_s()
        else:
            self.get_logger().warn('dropped non-finite /uav/odom',
                                   throttle_duration_sec=WARN_PERIOD_S)

    def _on_cmd_vel(self, msg: Twist) -> None:
        try:
            self._command = conv.twist_to_velocity(msg)
        except ValueError as error:
            self.get_logger().warn(f'dropped /cmd_vel: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)
            return
        self._command_time_s = self.world.time_s
        self._fresh_command = True

    def _steady_s(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    def _on_tick(self) -> None:
        with self.cycle_times.measure():
            self._tick()

    def _tick(self) -> None:
        if not self._vehicle_ready or self._vehicle_lost is not None:
            return
        now_s = self._steady_s()
        if not self._graph_ready and not self._wait_for_graph(now_s):
            return
        if self._world_started_s is None:
            self._start_world(now_s)
        if self._external and now_s - (self._vehicle_odom_s or self._world_started_s) > (
                self._p['vehicle_timeout_s']):
            self._lose_vehicle(f"no /uav/odom for {self._p['vehicle_timeout_s']} s")
            return
        if not self._p['lockstep']:
            self._follow_clock(now_s)
            return
        if self._period_start is None:
            self._period_start = now_s
        if self._fresh_command or now_s - self._period_start >= self._p['lockstep_timeout_s']:
            self._fresh_command = False
            self._period_start = now_s
            steps = max(1, round(self.scenario.ts / self._p['physics_step_s']))
            for step in range(steps):
                self._advance(self.scenario.ts / steps, period_end=step == steps - 1)

    def _start_world(self, now_s: float) -> None:
        """Start the world's t = 0 now, in ROS time (the stamps' epoch) and on the steady clock."""
        self._world_started_s = now_s
        if not self._use_sim_time:
            self._epoch_s = self.get_clock().now().nanoseconds * 1e-9 - self.world.time_s
        self.get_logger().info(f'the world starts (stamps from {self._epoch_s:.3f} s)')

    def _follow_clock(self, now_s: float) -> None:
        """Free-running: step the world up to the steady clock's time since the start."""
        step_s = self._p['physics_step_s']
        target_s = (now_s - self._world_started_s) * self._p['real_time_factor']
        behind_s = target_s - self.world.time_s
        if behind_s > self._p['max_catch_up_s']:
            # Too far behind (a stalled process): drop the lag rather than race through it;
            # the stamps keep following the world's time.
            dropped = behind_s - self._p['max_catch_up_s']
            self._world_started_s += dropped / self._p['real_time_factor']
            if not self._use_sim_time:
                self._epoch_s += dropped / self._p['real_time_factor']
            self.get_logger().warn(f'the simulator fell {behind_s:.2f} s behind real time; '
                                   f'dropping {dropped:.2f} s',
                                   throttle_duration_sec=WARN_PERIOD_S)
            target_s -= dropped
        while self.world.time_s + step_s / 2.0 <= target_s:
            self._advance(step_s)

    def _wait_for_graph(self, now_s: float) -> bool:
        """Whether the pipeline is up (and settled), or the wait timed out."""
        self._created_s = now_s if self._created_s is None else self._created_s
        if self._up_since_s is None and self._pipeline_is_up():
            self._up_since_s = now_s
        if self._up_since_s is not None:
            if now_s - self._up_since_s < self._p['settle_s']:
                return False
            self.get_logger().info('the pipeline is up')
        elif now_s - self._created_s < self._p['start_timeout_s']:
            return False
        else:
            self.get_logger().warn(f"the pipeline is not up after {self._p['start_timeout_s']}"
                                   f' s: starting')
        self._graph_ready = True
        return True

    def _advance(self, dt_s: float, period_end: bool | None = None) -> None:
        """
        Step the world by ``dt_s`` and publish what is due.

        ``period_end`` is None free-running (odometry at ``odom_rate_hz``, /clock every step);
        in lockstep it says whether this step ends the period: odometry and /clock are then
        published once per period, after the scan (why: docs/design/nodes.md, "Lockstep
        publishes once per period").
        """
        if self._external:
            uav = self.world.uav_state()
            position, velocity, orientation = self._vehicle_state or (
                uav.position, np.zeros(3), None)
            try:
                self.world.step_external(position, velocity, dt_s, orientation)
            except ValueError as error:  # a degenerate quaternion: keep the model's attitude
                self.get_logger().warn(f'vehicle state: {error}',
                                       throttle_duration_sec=WARN_PERIOD_S)
                self.world.step_external(position, velocity, dt_s)
        else:
            stale = self.world.time_s - self._command_time_s > self._p['stale_command_s']
            self.world.step(None if stale else self._command, dt_s)
        time_s = self.world.time_s
        stamp_s = self._epoch_s + time_s
        odom_due = (time_s + 1e-9 >= self._next_odom_s) if period_end is None else period_end
        # The scenario's faults apply (koopman_nav.sim.faults): scans come at lidar.rate_hz,
        # may be dropped or late (stamped with their capture) and lose points; the odometry
        # may be late and noisy. An external vehicle's odometry is its own.
        for scan in self.world.poll_scans():
            self.lidar_pub.publish(conv.points_to_cloud(scan.points, 'lidar',
                                                        self._epoch_s + scan.stamp_s))
        if odom_due:
            self._next_odom_s += 1.0 / self._p['odom_rate_hz']
            state = self.world.odometry() if self.odom_pub is not None else None
            if state is not None:
                odom_stamp_s = self._epoch_s + state.stamp_s
                self.odom_pub.publish(conv.odometry_from_state(
                    state.position, state.velocity, state.orientation, odom_stamp_s))
            if self.tf_broadcaster is not None:  # base_link -> lidar is on /tf_static
                state = self.world.uav_state()
                self.tf_broadcaster.sendTransform([
                    conv.transform_from_pose(state.position, state.orientation, stamp_s, 'map',
                                             'base_link')])
        if time_s + 1e-9 >= self._next_scan_s:  # the ground truth and the mission report
            self._next_scan_s += 1.0 / self.scenario.lidar.rate_hz
            truth = self.world.obstacles_truth()
            values = np.column_stack([truth.centers, truth.radii, truth.velocities])
            self.truth_pub.publish(conv.array_to_cloud(values, conv.OBSTACLE_FIELDS, 'map',
                                                       stamp_s))
            self._publish_mission()
        if self.clock_pub is not None and period_end is not False:
            self.clock_pub.publish(ClockMsg(clock=conv.seconds_to_stamp(time_s)))

    def _exit(self) -> None:
        self.get_logger().info('exit_on_mission_end: the simulator exits')
        self.context.try_shutdown()

    def _publish_mission(self) -> None:
        """Publish the mission status; its first final outcome (or a vehicle's loss) is latched."""
        if self._final_status is None:
            status = self.world.mission()
            if self._vehicle_lost is not None:
                status = replace(status, outcome='vehicle_lost')
            if status.finished:
                self._final_status = status
                self.get_logger().info(f'mission over: {status.outcome} at t = '
                                       f'{status.time_s:.1f} s')
                if self._p['exit_on_mission_end']:
                    self.create_timer(self._p['exit_delay_s'], guarded(self, self._exit),
                                      clock=self._steady)
        else:
            status = self._final_status
        self.mission_pub.publish(conv.mission_to_msg(status))


def main(args: list[str] | None = None) -> None:
    """Run the simulator node until shutdown (the Jazzy idiom: init returns None)."""
    run(SimulatorNode, args)


if __name__ == '__main__':
    main()
