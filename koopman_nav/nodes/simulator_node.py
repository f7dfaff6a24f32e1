"""The ``simulator`` node: the koopman_nav.sim World behind ROS 2 topics (stands in for Gazebo).

Publishes ``/lidar/points`` (PointCloud2 x y z, frame ``lidar``, at the LiDAR rate),
``/uav/odom`` (Odometry, ``map`` -> ``base_link``), ``/sim/obstacles`` (ground truth, fields
x y z radius vx vy vz, frame ``map``) and ``/clock`` when use_sim_time is set; subscribes
``/cmd_vel`` (Twist, linear = velocity reference in ``map``). A command older than
``stale_command_s`` makes the UAV hold position. Free-running, the world advances on a
steady wall timer at ``real_time_factor``; in lockstep it advances one control period (the
scenario's ts) once a new command arrived, or after ``lockstep_timeout_s`` of wall time.
"""

from __future__ import annotations

from dataclasses import fields
import math
from pathlib import Path

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2

from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.common import declare, run, WARN_PERIOD_S
from koopman_nav.nodes.qos import CLOCK_QOS, COMMAND_QOS, SENSOR_QOS, STATE_QOS
from koopman_nav.sim import LidarSpec, load_scenario, UavSimConfig, World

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
}


def default_scenario_path() -> Path:
    """The installed scenario (ament index), else the one in this checkout's config/."""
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
        p = declare(self, NODE_PARAMETERS, [('uav', UavSimConfig()), ('lidar', LidarSpec())])
        uav = UavSimConfig(**{f.name: type(f.default)(p[f'uav.{f.name}'])
                              for f in fields(UavSimConfig)})
        lidar = LidarSpec(**{f.name: (tuple(p[f'lidar.{f.name}'])
                                      if isinstance(f.default, tuple)
                                      else type(f.default)(p[f'lidar.{f.name}']))
                             for f in fields(LidarSpec)})
        path = p['scenario'] or str(default_scenario_path())
        self.scenario = load_scenario(path, lidar_defaults=lidar)
        seed = None if p['seed'] < 0 else p['seed']
        self.world = World(self.scenario, seed=seed, uav_config=uav)
        self._p = p
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._epoch_s = 0.0 if self._use_sim_time else self.get_clock().now().nanoseconds * 1e-9
        self._command = None
        self._command_time_s = -math.inf  # simulated time the last command arrived
        self._fresh_command = False
        self._period_start = None
        self._next_odom_s = 0.0
        self._next_scan_s = 0.0
        self.lidar_pub = self.create_publisher(PointCloud2, '/lidar/points', SENSOR_QOS)
        self.odom_pub = self.create_publisher(Odometry, '/uav/odom', STATE_QOS)
        self.truth_pub = self.create_publisher(PointCloud2, '/sim/obstacles', STATE_QOS)
        self.clock_pub = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                          if self._use_sim_time else None)
        self.create_subscription(Twist, '/cmd_vel', self._on_cmd_vel, COMMAND_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        period_s = p['physics_step_s'] / (1.0 if p['lockstep'] else p['real_time_factor'])
        self.create_timer(period_s, self._on_tick, clock=self._steady)
        self.get_logger().info(f'simulating {self.scenario.name} ({path}), seed '
                               f'{self.world.seed}, lockstep {p["lockstep"]}')

    def _on_cmd_vel(self, msg: Twist) -> None:
        try:
            self._command = conv.twist_to_velocity(msg)
        except ValueError as error:
            self.get_logger().warn(f'dropped /cmd_vel: {error}',
                                   throttle_duration_sec=WARN_PERIOD_S)
            return
        self._command_time_s = self.world.time_s
        self._fresh_command = True

    def _on_tick(self) -> None:
        if not self._p['lockstep']:
            self._advance(self._p['physics_step_s'])
            return
        now_s = self._steady.now().nanoseconds * 1e-9
        if self._period_start is None:
            self._period_start = now_s
        if self._fresh_command or now_s - self._period_start >= self._p['lockstep_timeout_s']:
            self._fresh_command = False
            self._period_start = now_s
            steps = max(1, round(self.scenario.ts / self._p['physics_step_s']))
            for _ in range(steps):
                self._advance(self.scenario.ts / steps)

    def _advance(self, dt_s: float) -> None:
        stale = self.world.time_s - self._command_time_s > self._p['stale_command_s']
        self.world.step(None if stale else self._command, dt_s)
        time_s = self.world.time_s
        stamp_s = self._epoch_s + time_s
        if self.clock_pub is not None:
            self.clock_pub.publish(ClockMsg(clock=conv.seconds_to_stamp(time_s)))
        if time_s + 1e-9 >= self._next_odom_s:
            self._next_odom_s += 1.0 / self._p['odom_rate_hz']
            state = self.world.uav_state()
            self.odom_pub.publish(conv.odometry_from_state(
                state.position, state.velocity, state.orientation, stamp_s))
        if time_s + 1e-9 >= self._next_scan_s:
            self._next_scan_s += 1.0 / self.scenario.lidar.rate_hz
            self.lidar_pub.publish(conv.points_to_cloud(self.world.lidar_scan().points, 'lidar',
                                                        stamp_s))
            truth = self.world.obstacles_truth()
            values = np.column_stack([truth.centers, truth.radii, truth.velocities])
            self.truth_pub.publish(conv.array_to_cloud(values, conv.OBSTACLE_FIELDS, 'map',
                                                       stamp_s))


def main(args: list[str] | None = None) -> None:
    """Run the simulator node until shutdown (the Jazzy idiom: init returns None)."""
    run(SimulatorNode, args)
