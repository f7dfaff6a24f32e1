"""
The simulated world: a scenario's moving obstacles, the LiDAR and the PX4-like UAV.

``World`` is the pure core that stands in for Gazebo + PX4 SITL. It never logs and never
imports rclpy; the ``simulator`` node and the headless closed loops both drive it through
``step``. Everything random (the random walks, the gusts, the range noise, the self points)
comes from independent streams spawned from one seed, so a scenario and a seed fix the run.

The sensors as a vehicle sees them (the scenario's ``faults:``, :mod:`koopman_nav.sim.faults`)
come through two methods, which the evaluator and the simulator node both call:
:meth:`World.poll_scans` (the LiDAR revolutions due at ``lidar.rate_hz``, minus the dropped ones,
delivered after the scan latency, with point dropout) and :meth:`World.odometry` (the state
``odometry_latency_s`` ago, plus noise). :meth:`World.lidar_scan` and :meth:`World.uav_state`
stay the perfect, instantaneous ones. :meth:`World.obstacles_future` is the oracle: the true
obstacle centres at future instants.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
import math

from koopman_nav.extrinsics import SensorMount
from koopman_nav.sim.faults import FaultSpec
from koopman_nav.sim.lidar import Lidar, Shapes
from koopman_nav.sim.motion import make_motion
from koopman_nav.sim.scenario import Scenario
from koopman_nav.sim.uav import UavModel, UavSimConfig
import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class LidarScan:
    """
    One LiDAR revolution.

    ``points`` (N, 3) [m] in the sensor frame ``lidar``; ``position`` (3,) [m] and
    ``orientation`` (4,) quaternion x, y, z, w of the sensor in ``map``; ``stamp_s`` [s].
    """

    points: NDArray[np.float64]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    stamp_s: float


@dataclass(frozen=True)
class UavState:
    """
    The UAV state in ``map``.

    ``position`` (3,) [m], ``velocity`` (3,) [m/s], ``stamp_s`` [s]; also ``orientation``
    (4,) quaternion x, y, z, w (thrust direction, yaw 0).
    """

    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    stamp_s: float
    orientation: NDArray[np.float64] = field(
        default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))


@dataclass(frozen=True)
class ObstaclesTruth:
    """
    Ground truth of the M obstacles.

    ``centers`` (M, 3) [m] (sphere centre, or the middle of a cylinder's axis), ``radii``
    (M,) [m], ``velocities`` (M, 3) [m/s]; also ``heights`` (M,) [m] (0 for spheres).
    """

    centers: NDArray[np.float64]
    radii: NDArray[np.float64]
    velocities: NDArray[np.float64]
    heights: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


MISSION_OUTCOMES = ('flying', 'goal_reached', 'collision', 'time_limit', 'vehicle_lost')
TIME_EPS_S = 1e-9  # [s] float slack of the time-limit test (times are sums of steps)
GROUND_Z_M = 0.0  # [m] height of the ground plane in map (koopman_nav.sim.uav stops the UAV there)
# Streams of the faults, spawned after the world's own (so a world without faults draws exactly
# the numbers it drew before faults existed): scan drops, point dropout, odometry noise.
FAULT_STREAMS = 3
# [s] odometry samples kept for the odometry latency, beyond the latency itself.
ODOMETRY_HISTORY_SLACK_S = 1.0


@dataclass(frozen=True)
class MissionStatus:
    """
    The mission now.

    Attributes
    ----------
    time_s: simulated time [s]; outcome: one of :data:`MISSION_OUTCOMES` ('flying' until the
    goal is reached, a collision happened, or the scenario's duration is over; a goal reached
    wins over a collision in the same instant, as the evaluator counts it);
    distance_to_goal_m: UAV centre to goal [m]; clearance_m: the nearest surface, obstacle or
    ground, minus the UAV radius now [m] (min of :meth:`World.clearance` and
    :meth:`World.ground_clearance`); min_clearance_m: the smallest so far [m];
    collisions: steps in collision (with an obstacle or the ground) so far; position: (3,) UAV
    position [m, map].

    """

    time_s: float
    outcome: str
    distance_to_goal_m: float
    clearance_m: float
    min_clearance_m: float
    collisions: int
    position: NDArray[np.float64]

    @property
    def finished(self) -> bool:
        """Whether the mission is over (any outcome but 'flying')."""
        return self.outcome != 'flying'


def surface_distances(point: NDArray[np.float64], shapes: Shapes) -> NDArray[np.float64]:
    """
    Signed distance (M,) [m] from ``point`` (3,) to each obstacle surface, spheres first.

    Negative inside. Cylinders are capped: the exact distance to the solid.
    """
    spheres = np.linalg.norm(shapes.sphere_centers - point, axis=1) - shapes.sphere_radii
    half = shapes.cylinder_heights / 2.0
    radial = (np.linalg.norm(point[:2] - shapes.cylinder_bases[:, :2], axis=1)
              - shapes.cylinder_radii)
    axial = np.abs(point[2] - (shapes.cylinder_bases[:, 2] + half)) - half
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
    cylinders = np.minimum(np.maximum(radial, axial), 0.0) + outside
    return np.concatenate([spheres, cylinders])


class World:
    """
    A scenario brought to life.

    Args:
    ----
    scenario: the obstacles, the mission, the LiDAR and the wind.
    seed: the seed of every random stream; None uses the scenario's seed (or 0).
    uav_config: the UAV model's parameters (default: PX4 defaults, see koopman_nav.sim.uav).
    lidar_mount: the LiDAR's base_link -> lidar transform (default: at the UAV centre, level).

    """

    def __init__(self, scenario: Scenario, seed: int | None = 0,
                 uav_config: UavSimConfig | None = None,
                 lidar_mount: SensorMount | None = None) -> None:
        if seed is None:
            seed = scenario.seed if scenario.seed is not None else 0
        self.scenario = scenario
        self.seed = int(seed)
        self.faults: FaultSpec = scenario.faults
        count = len(scenario.obstacles)
        sequence = np.random.SeedSequence(self.seed)
        streams = sequence.spawn(2 + count)
        self._drop_rng, self._dropout_rng, self._odometry_rng = (
            np.random.default_rng(stream) for stream in sequence.spawn(FAULT_STREAMS))
        uav_config = uav_config or UavSimConfig()
        if self.faults.command_latency_s:
            uav_config = replace(uav_config, command_latency_s=uav_config.command_latency_s
                                 + self.faults.command_latency_s)
        self._laws = [make_motion(spec.motion, np.random.default_rng(stream))
                      for spec, stream in zip(scenario.obstacles, streams[2:])]
        self._is_sphere = np.array([o.shape == 'sphere' for o in scenario.obstacles], bool)
        # Obstacles are kept spheres first, cylinders after; _order maps back to the scenario.
        self._order = np.concatenate([np.flatnonzero(self._is_sphere),
                                      np.flatnonzero(~self._is_sphere)]).astype(int)
        self._radii = np.array([o.radius for o in scenario.obstacles], dtype=float)
        self._heights = np.array([o.height or 0.0 for o in scenario.obstacles], dtype=float)
        self.uav = UavModel(uav_config, scenario.uav.start,
                            scenario.wind.mean, scenario.wind.gust_std,
                            np.random.default_rng(streams[0]))
        self.lidar = Lidar(scenario.lidar, np.random.default_rng(streams[1]))
        self.lidar_mount = lidar_mount or SensorMount()
        self._steps = 0
        self._time_s = 0.0
        self.collision_steps = 0
        self.ground_collision_steps = 0
        self.min_clearance_m = math.inf
        self.min_obstacle_clearance_m = math.inf
        self.min_ground_clearance_m = math.inf
        self._next_scan_s = 0.0
        self._pending_scans: deque[tuple[float, LidarScan]] = deque()
        self.scans_captured = 0
        self.scans_dropped = 0
        self._odometry_history: deque[tuple[float, NDArray[np.float64], NDArray[np.float64]]] = (
            deque())
        self._update_obstacles()
        self._record_odometry()

    # Bookkeeping, updated after every step (the state at the start is not counted):
    # collision_steps: steps with the UAV sphere inside an obstacle or the ground;
    # ground_collision_steps: those with the sphere below the ground (z < UAV radius);
    # min_clearance_m: the smallest clearance to anything [m]; min_obstacle_clearance_m and
    # min_ground_clearance_m: to the obstacles, and to the ground [m] (inf until a step, and
    # for the obstacles without any).

    @property
    def time_s(self) -> float:
        """Return the simulated time since the start [s]."""
        return self._time_s

    def _update_obstacles(self) -> None:
        states = [law.state(self._time_s) for law in self._laws]
        self._positions = np.array([s[0] for s in states]).reshape(-1, 3)
        self._velocities = np.array([s[1] for s in states]).reshape(-1, 3)
        sphere, cylinder = self._is_sphere, ~self._is_sphere
        self._shapes = Shapes(self._positions[sphere], self._radii[sphere],
                              self._positions[cylinder], self._radii[cylinder],
                              self._heights[cylinder])

    def step(self, v_ref_enu: ArrayLike | None, dt: float) -> None:
        """
        Advance obstacles and UAV by ``dt`` [s] under the velocity reference.

        Args:
        ----
        v_ref_enu: (3,) velocity reference [m/s, map], or None to hold position (a lost
            offboard link). It reaches the velocity loop after the command latency.
        dt: the step [s], > 0.

        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt: expected a positive number, got {dt!r}')
        self.uav.command(v_ref_enu)
        self.uav.advance(dt)
        self._advance_obstacles(dt)

    def step_external(self, position: ArrayLike, velocity: ArrayLike, dt: float,
                      orientation: ArrayLike | None = None) -> None:
        """
        Advance the obstacles by ``dt`` [s] around a UAV flown by someone else.

        The "external vehicle" mode: PX4 (SITL or real) flies the UAV and reports its state;
        the world keeps the obstacles, the LiDAR and the bookkeeping of collisions, with the
        UAV put where the vehicle says it is.

        Args:
        ----
        position: (3,) the vehicle's position [m, map].
        velocity: (3,) the vehicle's velocity [m/s, map].
        dt: the time step [s].
        orientation: (4,) quaternion x, y, z, w, or None to keep the thrust-axis attitude.

        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt: expected a positive number, got {dt!r}')
        self.uav.set_state(position, velocity, orientation)
        self._advance_obstacles(dt)

    def _advance_obstacles(self, dt: float) -> None:
        self._steps += 1
        self._time_s += dt
        self._update_obstacles()
        self._record_odometry()
        clearance = self.clearance()
        obstacles = float(clearance.min()) if clearance.size else math.inf
        ground = self.ground_clearance()
        self.min_obstacle_clearance_m = min(self.min_obstacle_clearance_m, obstacles)
        self.min_ground_clearance_m = min(self.min_ground_clearance_m, ground)
        self.min_clearance_m = min(self.min_clearance_m, obstacles, ground)
        if min(obstacles, ground) < 0.0:
            self.collision_steps += 1
        if ground < 0.0:
            self.ground_collision_steps += 1

    def lidar_scan(self) -> LidarScan:
        """Return a scan at the current instant, from the sensor where ``lidar_mount`` puts it."""
        position, orientation = self.lidar_mount.sensor_pose(self.uav.position,
                                                             self.uav.orientation_xyzw())
        points = self.lidar.scan(position, orientation, self._shapes)
        return LidarScan(points, position, orientation, self._time_s)

    # --- the sensors as the vehicle sees them (faults applied) ---------------------------

    def poll_scans(self) -> list[LidarScan]:
        """
        Return the LiDAR revolutions delivered by now, oldest first (call it every step).

        A revolution is captured at the first world instant at or after each multiple of
        1 / ``lidar.rate_hz``; it is lost with ``faults.lidar_drop_probability``; a kept one is
        delivered ``faults.scan_latency_s`` later (stamped with its capture time), each point
        lost with ``faults.point_dropout_fraction``. Without faults this is one scan per
        revolution, at once.
        """
        rate = self.scenario.lidar.rate_hz
        if self._time_s + TIME_EPS_S >= self._next_scan_s:
            # One capture per call even when the world stepped over several revolutions: the
            # sensor is at one place at one instant.
            while self._next_scan_s <= self._time_s + TIME_EPS_S:
                self._next_scan_s += 1.0 / rate
            self.scans_captured += 1
            faults = self.faults
            if faults.lidar_drop_probability and (
                    self._drop_rng.random() < faults.lidar_drop_probability):
                self.scans_dropped += 1
            else:
                scan = self.lidar_scan()
                if faults.point_dropout_fraction:
                    keep = (self._dropout_rng.random(scan.points.shape[0])
                            >= faults.point_dropout_fraction)
                    scan = replace(scan, points=scan.points[keep])
                self._pending_scans.append((self._time_s + faults.scan_latency_s, scan))
        delivered = []
        while self._pending_scans and self._pending_scans[0][0] <= self._time_s + TIME_EPS_S:
            delivered.append(self._pending_scans.popleft()[1])
        return delivered

    def _record_odometry(self) -> None:
        history = self._odometry_history
        history.append((self._time_s, self.uav.position.copy(), self.uav.velocity.copy()))
        horizon = self.faults.odometry_latency_s + ODOMETRY_HISTORY_SLACK_S
        while len(history) > 2 and history[1][0] < self._time_s - horizon:
            history.popleft()

    def odometry(self) -> UavState:
        """
        Return the UAV state as the odometry reports it now.

        The true state ``faults.odometry_latency_s`` ago (linear between the world's instants),
        plus Gaussian noise of ``faults.odometry_noise_std_m`` /
        ``odometry_velocity_noise_std_m_s``; stamped with the instant it describes. Without
        faults, :meth:`uav_state`.
        """
        faults = self.faults
        state = self.uav_state()
        if not (faults.odometry_latency_s or faults.odometry_noise_std_m
                or faults.odometry_velocity_noise_std_m_s):
            return state
        position, velocity, stamp = state.position, state.velocity, state.stamp_s
        if faults.odometry_latency_s:
            stamp = max(0.0, self._time_s - faults.odometry_latency_s)
            times = np.array([entry[0] for entry in self._odometry_history])
            positions = np.array([entry[1] for entry in self._odometry_history])
            velocities = np.array([entry[2] for entry in self._odometry_history])
            position = np.array([np.interp(stamp, times, positions[:, a]) for a in range(3)])
            velocity = np.array([np.interp(stamp, times, velocities[:, a]) for a in range(3)])
        noise = self._odometry_rng.standard_normal(6)
        position = position + faults.odometry_noise_std_m * noise[:3]
        velocity = velocity + faults.odometry_velocity_noise_std_m_s * noise[3:]
        return UavState(position, velocity, stamp, state.orientation)

    # --- the oracle --------------------------------------------------------------------------

    def obstacles_future(self, times_s: ArrayLike) -> NDArray[np.float64]:
        """
        Return the (M, T, 3) true obstacle centres [m] at the absolute times ``times_s`` (T,).

        In the scenario's order (a cylinder's is the middle of its axis). The random walks are
        generated forward on demand, so looking ahead does not change them.
        """
        times = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        centres = np.zeros((len(self._laws), times.size, 3))
        for index, law in enumerate(self._laws):
            for column, time_s in enumerate(times):
                centres[index, column] = law.state(float(time_s))[0]
        centres[:, :, 2] += self._heights[:, None] / 2.0
        return centres

    def enclosing_radii(self) -> NDArray[np.float64]:
        """
        Return the (M,) radius [m] of the sphere around each obstacle's centre enclosing it.

        The radius of a sphere, hypot(radius, height / 2) of a cylinder.
        """
        return np.hypot(self._radii, self._heights / 2.0)

    def uav_state(self) -> UavState:
        """Return the UAV's position, velocity and attitude now."""
        return UavState(self.uav.position.copy(), self.uav.velocity.copy(), self._time_s,
                        self.uav.orientation_xyzw())

    def obstacles_truth(self) -> ObstaclesTruth:
        """Where the obstacles are, in the scenario's order."""
        centers = self._positions.copy()
        centers[:, 2] += self._heights / 2.0
        return ObstaclesTruth(centers, self._radii.copy(), self._velocities.copy(),
                              self._heights.copy())

    def clearance(self) -> NDArray[np.float64]:
        """
        Return the (M,) distance [m] from the UAV's surface to each obstacle's surface.

        The distance from the UAV centre minus the UAV radius, in the scenario's order; a step
        with any value < 0 is a collision (so is one with :meth:`ground_clearance` < 0).
        """
        distances = surface_distances(self.uav.position, self._shapes)
        ordered = np.empty_like(distances)
        ordered[self._order] = distances
        return ordered - self.scenario.uav.radius

    def ground_clearance(self) -> float:
        """
        Return the height [m] of the UAV sphere's bottom above the ground.

        The UAV centre's height above :data:`GROUND_Z_M` minus the UAV radius; < 0 is a
        collision with the ground.
        """
        return float(self.uav.position[2]) - GROUND_Z_M - self.scenario.uav.radius

    def mission(self) -> MissionStatus:
        """Where the mission stands now (what the launcher and the evaluator stop on)."""
        goal = np.asarray(self.scenario.uav.goal, dtype=np.float64)
        clearance = self.clearance()
        nearest = min(float(clearance.min()) if clearance.size else math.inf,
                      self.ground_clearance())
        if self.goal_reached():
            outcome = 'goal_reached'
        elif self.collision_steps:
            outcome = 'collision'
        elif self._time_s >= self.scenario.duration_s - TIME_EPS_S:
            outcome = 'time_limit'
        else:
            outcome = 'flying'
        return MissionStatus(
            time_s=self._time_s, outcome=outcome,
            distance_to_goal_m=float(np.linalg.norm(self.uav.position - goal)),
            clearance_m=nearest, min_clearance_m=min(self.min_clearance_m, nearest),
            collisions=int(self.collision_steps), position=self.uav.position.copy())

    def goal_reached(self) -> bool:
        """Whether the UAV is within the goal tolerance of the goal."""
        goal = np.asarray(self.scenario.uav.goal)
        return bool(np.linalg.norm(self.uav.position - goal) <= self.scenario.uav.goal_tolerance_m)
