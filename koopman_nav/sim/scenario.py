"""
Scenario files: the frozen dataclasses that mirror ``config/scenarios/*.yaml``, and the loader.

A scenario is the mission (UAV start, goal, safety radius), the moving obstacles with their
motion laws, optional LiDAR overrides and optional wind. Units are SI; positions are in the ENU
``map`` frame, z up, and the ground is the plane z = 0. Every validation error names the key
path, e.g. ``obstacles[2].motion.radius: expected a positive number, got -1``.

The loader also rejects what is not physical (each message names the key): a start or goal
inside an obstacle (at t = 0) or below the ground, a start or goal farther than
:data:`MAX_COORDINATE_M` from the origin, an obstacle faster than
:data:`koopman_nav.sim.motion_specs.MAX_OBSTACLE_SPEED_M_S`,
a LiDAR of more than :data:`MAX_LIDAR_RAYS` rays per revolution or faster than
:data:`MAX_LIDAR_RATE_HZ`, a wind above :data:`MAX_WIND_M_S`, a duration above
:data:`MAX_DURATION_S`. The optional ``faults:`` section (:class:`koopman_nav.sim.faults.
FaultSpec`) degrades the sensors and the command link.

A cylinder is vertical; the z of its motion is the height of its base, so a cylinder whose
motion has z = 0 stands on the ground. A sphere's motion gives its centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
import math
from pathlib import Path
from typing import Any

from koopman_nav.sim.faults import FaultSpec, NO_FAULTS
from koopman_nav.sim.motion_specs import (check_speed, Motion, parse_motion, parse_vec3,
                                          StaticMotion, Vec3)
from koopman_nav.validation import (check_keys, integer, key_error, mapping, non_negative_number,
                                    positive, sequence, vector)
import numpy as np
import yaml

SHAPES = ('sphere', 'cylinder')
# Bounds of what a scenario may ask for: beyond them the input is a typo or garbage, and the
# simulator would fly (or allocate) nonsense. A multicopter's world is a few km across; the
# paper's LiDAR fires 28,800 rays per revolution at 5 Hz.
MAX_COORDINATE_M = 1.0e4  # [m] largest |coordinate| of the start and the goal
MAX_LIDAR_RAYS = 1_000_000  # [-] channels x horizontal samples (+ self points) per revolution
MAX_LIDAR_RATE_HZ = 100.0  # [Hz] revolutions per second
MAX_LIDAR_RANGE_M = 1000.0  # [m]
MAX_WIND_M_S = 30.0  # [m/s] mean wind speed and gust std (a storm; no multicopter flies it)
MAX_DURATION_S = 86400.0  # [s] mission time limit (a day)


# --- scenario parts -----------------------------------------------------------------------

@dataclass(frozen=True)
class UavSpec:
    """
    The mission: start, goal, safety radius and goal tolerance.

    ``start`` and ``goal`` [m, ENU map], safety ``radius`` R [m] and the
    ``goal_tolerance_m`` [m] within which the goal counts as reached.
    """

    start: Vec3
    goal: Vec3
    radius: float
    goal_tolerance_m: float


@dataclass(frozen=True)
class ObstacleSpec:
    """
    One obstacle: its shape, size and motion.

    ``shape`` ('sphere' or 'cylinder'), ``radius`` [m], ``height`` [m] (cylinders only;
    None for spheres) and its ``motion`` law.
    """

    shape: str
    radius: float
    motion: Motion
    height: float | None = None


@dataclass(frozen=True)
class LidarSpec:
    """
    The spinning multi-channel LiDAR (defaults: the paper's 20 m range and 0.01 m noise).

    ``channels`` beams spread evenly over ``vertical_fov_deg`` (min, max) [deg], each sampled
    ``horizontal_samples`` times per revolution at ``rate_hz`` revolutions per second;
    ``noise_std_m`` is the Gaussian range noise [m]; ``self_points`` airframe returns per scan
    (0 = none) which perception must drop.
    """

    range_m: float = 20.0
    channels: int = 16
    vertical_fov_deg: tuple[float, float] = (-15.0, 15.0)
    horizontal_samples: int = 1800
    rate_hz: float = 5.0
    noise_std_m: float = 0.01
    self_points: int = 0


@dataclass(frozen=True)
class WindSpec:
    """Wind: ``mean`` velocity [m/s, ENU] and ``gust_std`` [m/s] of the gusts on each axis."""

    mean: Vec3 = (0.0, 0.0, 0.0)
    gust_std: float = 0.0


def _parse_lidar(data: Any, path: str, defaults: LidarSpec) -> LidarSpec:
    data = mapping(data, path)
    check_keys(data, path, (), tuple(f.name for f in fields(LidarSpec)))
    merged = {f.name: getattr(defaults, f.name) for f in fields(LidarSpec)}
    merged.update(data)
    fov = vector(merged['vertical_fov_deg'], f'{path}.vertical_fov_deg', 2)
    if not -90.0 <= fov[0] <= fov[1] <= 90.0:
        raise key_error(f'{path}.vertical_fov_deg',
                        f'expected -90 <= min <= max <= 90, got {list(fov)}')
    spec = LidarSpec(
        range_m=positive(merged['range_m'], f'{path}.range_m'),
        channels=integer(merged['channels'], f'{path}.channels', 1),
        vertical_fov_deg=fov,  # type: ignore[arg-type]
        horizontal_samples=integer(merged['horizontal_samples'],
                                   f'{path}.horizontal_samples', 1),
        rate_hz=positive(merged['rate_hz'], f'{path}.rate_hz'),
        noise_std_m=non_negative_number(merged['noise_std_m'], f'{path}.noise_std_m'),
        self_points=integer(merged['self_points'], f'{path}.self_points', 0))
    check_lidar_bounds(spec, path)
    return spec


def check_lidar_bounds(spec: LidarSpec, path: str = 'lidar') -> None:
    """
    Raise ValueError naming the key when the LiDAR is unbounded.

    Too many rays, too fast, too far: a 1e11-ray LiDAR would try to allocate hundreds of
    GiB.
    """
    rays = spec.channels * spec.horizontal_samples
    if rays > MAX_LIDAR_RAYS:
        key = 'channels' if spec.channels > spec.horizontal_samples else 'horizontal_samples'
        raise key_error(f'{path}.{key}', f'channels x horizontal_samples = {rays} rays per '
                        f'revolution, more than {MAX_LIDAR_RAYS}')
    if spec.self_points > MAX_LIDAR_RAYS:
        raise key_error(f'{path}.self_points', f'expected at most {MAX_LIDAR_RAYS}, got '
                        f'{spec.self_points}')
    if spec.rate_hz > MAX_LIDAR_RATE_HZ:
        raise key_error(f'{path}.rate_hz', f'expected at most {MAX_LIDAR_RATE_HZ:g} Hz, got '
                        f'{spec.rate_hz:g}')
    if spec.range_m > MAX_LIDAR_RANGE_M:
        raise key_error(f'{path}.range_m', f'expected at most {MAX_LIDAR_RANGE_M:g} m, got '
                        f'{spec.range_m:g}')


@dataclass(frozen=True)
class Scenario:
    """
    A whole scenario, as in ``config/scenarios/*.yaml``.

    ``duration_s`` [s] is the mission time limit, ``ts`` [s] the control period of the nodes,
    ``seed`` the optional default seed (None when the file gives none).
    """

    name: str
    duration_s: float
    ts: float
    uav: UavSpec
    obstacles: tuple[ObstacleSpec, ...]
    lidar: LidarSpec = field(default_factory=LidarSpec)
    wind: WindSpec = field(default_factory=WindSpec)
    seed: int | None = None
    faults: FaultSpec = NO_FAULTS

    @classmethod
    def from_dict(cls, data: Any, lidar_defaults: LidarSpec | None = None) -> Scenario:
        """
        Validate a parsed scenario document and build the Scenario.

        Args:
        ----
        data: the YAML document as a mapping.
        lidar_defaults: LiDAR values the document's ``lidar:`` section overrides (default:
            the LidarSpec defaults, equal to config/koopman_nav.yaml).

        Raises
        ------
        ValueError naming the key path of the first problem found.

        """
        data = mapping(data, 'scenario')
        check_keys(data, '', ('name', 'duration_s', 'ts', 'uav', 'obstacles'),
                   ('seed', 'lidar', 'wind', 'description', 'faults'))
        if not isinstance(data['name'], str) or not data['name']:
            raise key_error('name', f'expected a non-empty string, got {data["name"]!r}')
        seed = data.get('seed')
        if seed is not None:
            seed = integer(seed, 'seed', 0)
        uav_data = mapping(data['uav'], 'uav')
        check_keys(uav_data, 'uav', ('start', 'goal', 'radius', 'goal_tolerance_m'))
        uav = UavSpec(parse_vec3(uav_data['start'], 'uav.start'),
                      parse_vec3(uav_data['goal'], 'uav.goal'),
                      positive(uav_data['radius'], 'uav.radius'),
                      positive(uav_data['goal_tolerance_m'], 'uav.goal_tolerance_m'))
        raw_obstacles = data['obstacles']
        if raw_obstacles is None:
            raw_obstacles = []
        raw_obstacles = sequence(raw_obstacles, 'obstacles')
        obstacles = tuple(_parse_obstacle(item, f'obstacles[{index}]')
                          for index, item in enumerate(raw_obstacles))
        lidar_defaults = lidar_defaults or LidarSpec()
        lidar = (_parse_lidar(data['lidar'], 'lidar', lidar_defaults)
                 if data.get('lidar') is not None else lidar_defaults)
        wind = WindSpec()
        if data.get('wind') is not None:
            wind_data = mapping(data['wind'], 'wind')
            check_keys(wind_data, 'wind', (), ('mean', 'gust_std'))
            wind = WindSpec(parse_vec3(wind_data.get('mean', (0.0, 0.0, 0.0)), 'wind.mean'),
                            non_negative_number(wind_data.get('gust_std', 0.0), 'wind.gust_std'))
            for key, value in (('mean', math.hypot(*wind.mean)), ('gust_std', wind.gust_std)):
                if value > MAX_WIND_M_S:
                    raise key_error(f'wind.{key}', f'{value:g} m/s exceeds {MAX_WIND_M_S:g} m/s')
        if lidar is lidar_defaults:
            check_lidar_bounds(lidar, 'lidar')
        faults = (FaultSpec.from_dict(data['faults'], 'faults')
                  if data.get('faults') is not None else NO_FAULTS)
        _check_mission(uav, obstacles)
        duration = positive(data['duration_s'], 'duration_s')
        if duration > MAX_DURATION_S:
            raise key_error('duration_s',
                            f'expected at most {MAX_DURATION_S:g} s, got {duration:g}')
        return cls(name=data['name'], duration_s=duration,
                   ts=positive(data['ts'], 'ts'), uav=uav, obstacles=obstacles, lidar=lidar,
                   wind=wind, seed=seed, faults=faults)


def _check_mission(uav: UavSpec, obstacles: Sequence[ObstacleSpec]) -> None:
    """
    Raise ValueError naming the key when the start or goal is not a valid position.

    That is out of the world (below the ground, too far) or inside an obstacle.
    """
    # Imported here: these modules import this one (the scenario dataclasses).
    from koopman_nav.sim.lidar import Shapes
    from koopman_nav.sim.motion import make_motion
    from koopman_nav.sim.world import surface_distances

    for key, point in (('start', uav.start), ('goal', uav.goal)):
        if max(abs(c) for c in point) > MAX_COORDINATE_M:
            raise key_error(f'uav.{key}', f'{list(point)} is farther than {MAX_COORDINATE_M:g} m '
                            f'from the origin on an axis')
        if point[2] - uav.radius < 0.0:
            raise key_error(f'uav.{key}', f'{list(point)} puts the UAV sphere (radius '
                            f'{uav.radius:g} m) below the ground z = 0')
    if not obstacles:
        return
    positions = np.array([make_motion(o.motion, np.random.default_rng(0)).state(0.0)[0]
                          for o in obstacles])
    sphere = np.array([o.shape == 'sphere' for o in obstacles])
    radii = np.array([o.radius for o in obstacles])
    heights = np.array([o.height or 0.0 for o in obstacles])
    shapes = Shapes(positions[sphere], radii[sphere], positions[~sphere], radii[~sphere],
                    heights[~sphere])
    order = np.concatenate([np.flatnonzero(sphere), np.flatnonzero(~sphere)])
    # The start is checked against every obstacle at t = 0 (the UAV would begin in a
    # collision); the goal only against the static ones (a mover may start at the goal and
    # leave it, as in head_on.yaml; a static obstacle on the goal makes it unreachable).
    static = np.array([isinstance(o.motion, StaticMotion) for o in obstacles])[order]
    for key, point in (('start', uav.start), ('goal', uav.goal)):
        distances = surface_distances(np.asarray(point, dtype=float), shapes)
        inside = np.flatnonzero((distances < uav.radius) & (static | (key == 'start')))
        if inside.size:
            index = int(order[inside[0]])
            raise key_error(f'uav.{key}', f'{list(point)} is inside obstacles[{index}] at t = 0 '
                            f'(surface distance {distances[inside[0]]:.3f} m < UAV radius '
                            f'{uav.radius:g} m)')


def _parse_obstacle(data: Any, path: str) -> ObstacleSpec:
    data = mapping(data, path)
    check_keys(data, path, ('shape', 'radius', 'motion'), ('height',))
    shape = data['shape']
    if shape not in SHAPES:
        raise key_error(f'{path}.shape', f'expected one of {", ".join(SHAPES)}, got {shape!r}')
    radius = positive(data['radius'], f'{path}.radius')
    height = None
    if shape == 'cylinder':
        if 'height' not in data:
            raise key_error(f'{path}.height', 'missing required key (cylinders need a height)')
        height = positive(data['height'], f'{path}.height')
    motion = parse_motion(data['motion'], f'{path}.motion')
    check_speed(motion, f'{path}.motion')
    return ObstacleSpec(shape, radius, motion, height)


def load_scenario(path: str | Path, lidar_defaults: LidarSpec | None = None) -> Scenario:
    """
    Read and validate a scenario YAML file.

    Args:
    ----
    path: the scenario file.
    lidar_defaults: LiDAR values the file's ``lidar:`` section overrides.

    Raises
    ------
    ValueError (prefixed with the file name) when the file is not a valid scenario.

    """
    with open(path, encoding='utf-8') as stream:
        try:
            document = yaml.safe_load(stream)
        except yaml.YAMLError as error:
            raise ValueError(f'{path}: not valid YAML ({error})') from None
    try:
        return Scenario.from_dict(document, lidar_defaults)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from None
