"""
The replay's core: perception, tracker and control step fed as the graph feeds them.

:class:`ReplayCore`, its parameters, and :func:`record_scenario`, which writes a recording
from the headless loop (the tests replay it). :mod:`koopman_nav.replay` compares a recording's
commands with the replayed ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any

from koopman_nav import recording
from koopman_nav.evaluate import load_configs, LoopConfigs
from koopman_nav.extrinsics import SensorMount
from koopman_nav.parameters import read_node_parameters
from koopman_nav.perception import detect, Detections, Pose
from koopman_nav.pipeline import ControlOutput, ControlStep
from koopman_nav.tracking import Tracker, tracks_from_rows
from koopman_nav.tracking.tracker import tracks_to_rows
import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_MAX_POSE_AGE_S = 0.1  # [s] perception_module's and obstacle_tracker's default
DEFAULT_STALE_INPUT_S = 0.5  # [s] koopman_mpc's default
DEFAULT_LIDAR_FRAME = 'lidar'  # perception_module's defaults
DEFAULT_MAX_POINTS = 300000
COMMAND_LAG_NS = 1_000_000  # [ns] record_scenario logs a command this long after its scan


@dataclass(frozen=True)
class ReplayParameters:
    """
    The nodes' parameters the replay needs besides the cores' configs.

    Perception's ``max_pose_age_s``, ``lidar_frame``, ``max_points`` and ``lidar_mount``
    (base_link -> lidar), koopman_mpc's ``stale_input_s`` and ``goal``.
    """

    max_pose_age_s: float = DEFAULT_MAX_POSE_AGE_S
    stale_input_s: float = DEFAULT_STALE_INPUT_S
    goal: tuple[float, float, float] | None = None
    mount: SensorMount = field(default_factory=SensorMount)
    lidar_frame: str = DEFAULT_LIDAR_FRAME
    max_points: int = DEFAULT_MAX_POINTS

    @classmethod
    def from_file(cls, path: str | Path) -> 'ReplayParameters':
        """Read them from the nodes' parameter file (absent ones keep the nodes' defaults)."""
        perception = read_node_parameters(path, 'perception_module')
        mpc = read_node_parameters(path, 'koopman_mpc')
        goal = mpc.get('goal')
        mount = (SensorMount.from_parameters(perception)
                 if {'lidar_mount.translation_m', 'lidar_mount.rpy_deg'} <= set(perception)
                 else SensorMount())
        return cls(float(perception.get('max_pose_age_s', DEFAULT_MAX_POSE_AGE_S)),
                   float(mpc.get('stale_input_s', DEFAULT_STALE_INPUT_S)),
                   None if goal is None else tuple(float(c) for c in goal), mount,
                   str(perception.get('lidar_frame', DEFAULT_LIDAR_FRAME)),
                   int(perception.get('max_points', DEFAULT_MAX_POINTS)))


def _mcap_io():
    """
    Import and return the rclpy side of the recording.

    Imported only when a file is read or written: the rest of this module imports without ROS.
    """
    from koopman_nav.nodes import mcap_io
    return mcap_io


def _through_float32(values: ArrayLike) -> NDArray[np.float64]:
    """Round float64 values through float32, as a PointCloud2 field does."""
    return np.asarray(values, dtype=np.float64).astype(np.float32).astype(np.float64)


class ReplayCore:
    """
    Perception, tracker and control step, fed as the graph feeds them; no rclpy.

    ``add_odometry`` every pose first (or as they come), ``add_scan`` each cloud, ``control``
    for each command.
    """

    def __init__(self, configs: LoopConfigs, goal: ArrayLike,
                 parameters: 'ReplayParameters | None' = None) -> None:
        parameters = parameters or ReplayParameters()
        self.configs = configs
        self.goal = np.asarray(goal, dtype=np.float64).reshape(3)
        self.max_pose_age_s = float(parameters.max_pose_age_s)
        self.mount = parameters.mount
        self.max_points = int(parameters.max_points)
        self.tracker = Tracker(configs.tracking)
        self.control_step = ControlStep(configs.mpc, configs.prediction, configs.pipeline)
        self.v_max = np.asarray(configs.mpc.max_velocity_m_s, dtype=np.float64)
        self._stamps: list[float] = []
        self._poses: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        self.tracks_stamp_s: float | None = None
        self.tracks: list = []
        self.scans = 0
        self.skipped_scans = 0
        self.detections = 0
        self.fallbacks = 0  # replayed plans that fell back (a solver limit, infeasibility)

    def add_odometry(self, stamp_s: float, position: ArrayLike, orientation: ArrayLike) -> None:
        """
        Add the base's pose [m, map] and quaternion xyzw at ``stamp_s``.

        The sensor's pose (the mount composed on it) is kept, as perception and the tracker
        keep it.
        """
        sensor_position, sensor_orientation = self.mount.sensor_pose(position, orientation)
        self._stamps.append(float(stamp_s))
        self._poses.append((np.asarray(sensor_position, dtype=np.float64),
                            np.asarray(sensor_orientation, dtype=np.float64)))

    def pose_at(self, stamp_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Return the pose nearest ``stamp_s`` within max_pose_age_s, else None."""
        if not self._stamps:
            return None
        stamps = np.asarray(self._stamps)
        index = int(np.argmin(np.abs(stamps - stamp_s)))
        if abs(stamps[index] - stamp_s) > self.max_pose_age_s:
            return None
        return self._poses[index]

    def add_scan(self, stamp_s: float, points: ArrayLike) -> bool:
        """
        Detect and track one cloud (N, 3) [m, sensor frame, valid returns].

        False when skipped (no pose, or not after the previous scan).
        """
        pose = self.pose_at(stamp_s)
        if pose is None:
            self.skipped_scans += 1
            return False
        position, orientation = pose
        points = np.asarray(points)
        if len(points) > self.max_points:  # perception's even thinning
            points = points[::-(-len(points) // self.max_points)]
        found = detect(points, Pose(position, orientation), self.configs.perception)
        values = _through_float32(np.column_stack([found.centres, found.radii]))
        skipped = self.tracker.stats.skipped_times
        self.tracker.update(stamp_s, Detections(values[:, :3], values[:, 3]), position,
                            orientation)
        if self.tracker.stats.skipped_times > skipped:
            self.skipped_scans += 1
            return False
        self.scans += 1
        self.detections += len(found.radii)
        confirmed = [t for t in self.tracker.tracks if t.confirmed]
        table = _through_float32(tracks_to_rows(confirmed, stamp_s))
        self.tracks = tracks_from_rows(table, stamp_s)
        self.tracks_stamp_s = float(stamp_s)
        return True

    def control(self, position: ArrayLike,
                velocity: ArrayLike) -> tuple[NDArray[np.float64], ControlOutput]:
        """Run one period on the newest tracks: (command clipped to +-v_max, output)."""
        t = self.tracks_stamp_s if self.tracks_stamp_s is not None else 0.0
        output = self.control_step.step(t, position, velocity, self.goal, self.tracks)
        self.fallbacks += bool(output.plan.fallback)
        command = np.asarray(output.command, dtype=np.float64)
        if not np.all(np.isfinite(command)):
            command = np.zeros(3)
        return np.clip(command, -self.v_max, self.v_max), output


# --- a recording from the headless loop ---------------------------------------------------------

def record_scenario(scenario: Any, path: str | Path, configs: LoopConfigs | None = None,
                    seed: int | None = None, max_steps: int | None = None,
                    odom_per_period: int = 1) -> dict[str, int]:
    """
    Fly ``scenario`` in lockstep through the simulator and the core, and record it.

    ``scenario`` is a Scenario or its YAML path; one command per period Ts through the
    :class:`ReplayCore`, recorded as the graph would record it: LiDAR clouds, odometry,
    commands, detections, tracks, the true obstacles, the mission and the predicted paths;
    the goal, scenario and seed in the ``koopman_nav`` metadata.

    Log time of period k is k Ts (the command 1 ms later). Returns the message counts per topic.
    """
    from koopman_nav import ros_conversions as conv
    from koopman_nav.sim import load_scenario, Scenario, World

    configs = configs or load_configs()
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, lidar_defaults=configs.lidar)
    world = World(scenario, seed=seed, uav_config=configs.uav)
    goal = np.asarray(scenario.uav.goal, dtype=np.float64)
    core = ReplayCore(configs, goal)
    ts = scenario.ts
    ns_per_s = 1_000_000_000
    steps = int(math.floor(scenario.duration_s / ts + 1e-9))
    if max_steps is not None:
        steps = min(steps, max_steps)
    metadata = {'goal': goal.tolist(), 'scenario': scenario.name, 'seed': world.seed,
                'source': 'koopman_nav.replay.record_scenario'}
    with _mcap_io().McapRecorder(path, metadata=metadata) as recorder:
        for k in range(steps):
            # The instant as the messages carry it (whole nanoseconds), as the nodes see it.
            t = conv.stamp_to_seconds(conv.seconds_to_stamp(world.time_s))
            log_ns = int(round(t * ns_per_s))
            state = world.uav_state()
            odometry = conv.odometry_from_state(state.position, state.velocity,
                                                state.orientation, t)
            recorder.write(recording.ODOM_TOPIC, odometry, log_ns)
            # The state as the nodes read it off the message (the twist is in base_link).
            position, velocity, orientation, _ = conv.odometry_to_arrays(odometry)
            core.add_odometry(t, position, orientation)
            scan = world.lidar_scan()
            cloud = conv.points_to_cloud(scan.points, 'lidar', t)
            recorder.write(recording.LIDAR_TOPIC, cloud, log_ns)
            truth = world.obstacles_truth()
            recorder.write(recording.TRUTH_TOPIC, conv.array_to_cloud(
                np.column_stack([truth.centers, truth.radii, truth.velocities]),
                conv.OBSTACLE_FIELDS, 'map', t), log_ns)
            recorder.write(recording.MISSION_TOPIC, conv.mission_to_msg(world.mission()),
                           log_ns)
            if world.mission().finished:
                break
            core.add_scan(t, conv.cloud_to_points(cloud))  # float32, as perception reads it
            recorder.write(recording.TRACKS_TOPIC, conv.array_to_cloud(
                _track_rows(core), conv.TRACK_FIELDS, 'map', t), log_ns)
            command, output = core.control(position, velocity)
            recorder.write(recording.CMD_TOPIC, conv.velocity_to_twist(command),
                           log_ns + COMMAND_LAG_NS)
            recorder.write(recording.PLAN_TOPIC, conv.positions_to_path(
                output.plan.states[:, :3], 'map', t), log_ns + COMMAND_LAG_NS)
            recorder.write(recording.MARKERS_TOPIC, conv.control_output_to_markers(
                output, 'map', t), log_ns + COMMAND_LAG_NS)
            world.step(command, ts)
            for j in range(1, odom_per_period):  # odometry between scans: the state held
                sub_ns = log_ns + int(j * ts * ns_per_s / odom_per_period)
                recorder.write(recording.ODOM_TOPIC, conv.odometry_from_state(
                    state.position, state.velocity, state.orientation, sub_ns / ns_per_s),
                    sub_ns)
        counts = dict(recorder.counts)
    return counts


def _track_rows(core: ReplayCore) -> NDArray[np.float64]:
    """Return the rows of ``obstacles/tracks`` for the core's current tracks."""
    return tracks_to_rows(core.tracks, core.tracks_stamp_s or 0.0)
