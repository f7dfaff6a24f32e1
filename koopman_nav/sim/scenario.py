"""
Scenario files: the frozen dataclasses that mirror ``config/scenarios/*.yaml``, and the loader.

A scenario is the mission (UAV start, goal, safety radius), the moving obstacles with their
motion laws, optional LiDAR overrides and optional wind. Units are SI; positions are in the ENU
``map`` frame, z up, and the ground is the plane z = 0. Every validation error names the key
path, e.g. ``obstacles[2].motion.radius: expected a positive number, got -1``.

The loader also rejects what is not physical (each message names the key): a start or goal
inside an obstacle (at t = 0) or below the ground, a start or goal farther than
:data:`MAX_COORDINATE_M` from the origin, an obstacle faster than :data:`MAX_OBSTACLE_SPEED_M_S`,
a LiDAR of more than :data:`MAX_LIDAR_RAYS` rays per revolution or faster than
:data:`MAX_LIDAR_RATE_HZ`, a wind above :data:`MAX_WIND_M_S`, a duration above
:data:`MAX_DURATION_S`. The optional ``faults:`` section (:class:`koopman_nav.sim.faults.
FaultSpec`) degrades the sensors and the command link.

A cylinder is vertical; the z of its motion is the height of its base, so a cylinder whose
motion has z = 0 stands on the ground. A sphere's motion gives its centre.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
import math
import numbers
from pathlib import Path
from typing import Any, ClassVar, Union

from koopman_nav.sim.faults import FaultSpec, NO_FAULTS
import numpy as np
import yaml

Vec3 = tuple[float, float, float]
SHAPES = ('sphere', 'cylinder')
# Bounds of what a scenario may ask for: beyond them the input is a typo or garbage, and the
# simulator would fly (or allocate) nonsense. A multicopter's world is a few km across; the
# fastest obstacle the predictors model moves at 15 m/s (prediction.max_speed_m_s), twice that
# is allowed; the paper's LiDAR fires 28,800 rays per revolution at 5 Hz.
MAX_COORDINATE_M = 1.0e4  # [m] largest |coordinate| of the start and the goal
MAX_OBSTACLE_SPEED_M_S = 30.0  # [m/s] fastest obstacle
MAX_LIDAR_RAYS = 1_000_000  # [-] channels x horizontal samples (+ self points) per revolution
MAX_LIDAR_RATE_HZ = 100.0  # [Hz] revolutions per second
MAX_LIDAR_RANGE_M = 1000.0  # [m]
MAX_WIND_M_S = 30.0  # [m/s] mean wind speed and gust std (a storm; no multicopter flies it)
MAX_DURATION_S = 86400.0  # [s] mission time limit (a day)


# --- validation helpers -------------------------------------------------------------------

def _fail(path: str, message: str) -> ValueError:
    return ValueError(f'{path}: {message}')


def _mapping(value: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _fail(path, f'expected a mapping, got {value!r}')
    return value


def _check_keys(data: Mapping[str, Any], path: str, required: Sequence[str],
                optional: Sequence[str] = ()) -> None:
    prefix = f'{path}.' if path else ''
    for key in data:
        if key not in required and key not in optional:
            allowed = ', '.join(sorted([*required, *optional]))
            raise _fail(f'{prefix}{key}', f'unknown key (allowed: {allowed})')
    for key in required:
        if key not in data:
            raise _fail(f'{prefix}{key}', 'missing required key')


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(
            value):
        raise _fail(path, f'expected a finite number, got {value!r}')
    return float(value)


def _positive(value: Any, path: str) -> float:
    if (isinstance(value, bool) or not isinstance(value, numbers.Real)
            or not math.isfinite(value) or value <= 0):
        raise _fail(path, f'expected a positive number, got {value!r}')
    return float(value)


def _non_negative(value: Any, path: str) -> float:
    if (isinstance(value, bool) or not isinstance(value, numbers.Real)
            or not math.isfinite(value) or value < 0):
        raise _fail(path, f'expected a non-negative number, got {value!r}')
    return float(value)


def _positive_int(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise _fail(path, f'expected a positive integer, got {value!r}')
    return int(value)


def _non_negative_int(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise _fail(path, f'expected a non-negative integer, got {value!r}')
    return int(value)


def _bool(value: Any, path: str) -> bool:
    if not isinstance(value, bool):
        raise _fail(path, f'expected true or false, got {value!r}')
    return value


def _vector(value: Any, path: str, size: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or len(
            value) != size:
        raise _fail(path, f'expected a list of {size} numbers, got {value!r}')
    return tuple(_number(item, f'{path}[{index}]') for index, item in enumerate(value))


def _vec3(value: Any, path: str) -> Vec3:
    return _vector(value, path, 3)  # type: ignore[return-value]


def _bounds(value: Any, path: str) -> tuple[Vec3, Vec3]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or len(
            value) != 2:
        raise _fail(path, f'expected [[xmin, ymin, zmin], [xmax, ymax, zmax]], got {value!r}')
    low, high = _vec3(value[0], f'{path}[0]'), _vec3(value[1], f'{path}[1]')
    for axis, (lo, hi) in enumerate(zip(low, high)):
        if lo > hi:
            raise _fail(f'{path}', f'min > max on axis {"xyz"[axis]} ({lo} > {hi})')
    return low, high


def _inside(point: Vec3, bounds: tuple[Vec3, Vec3], path: str) -> None:
    low, high = bounds
    if any(p < lo or p > hi for p, lo, hi in zip(point, low, high)):
        raise _fail(path, f'{list(point)} lies outside the bounds {[list(low), list(high)]}')


# --- motion laws --------------------------------------------------------------------------

@dataclass(frozen=True)
class StaticMotion:
    """An obstacle that does not move: ``position`` [m]."""

    type: ClassVar[str] = 'static'  # noqa: A003 (the scenario key)
    position: Vec3


@dataclass(frozen=True)
class LinearMotion:
    """Constant velocity from ``start`` [m] at ``velocity`` [m/s], reflecting at ``bounds``."""

    type: ClassVar[str] = 'linear'  # noqa: A003 (the scenario key)
    start: Vec3
    velocity: Vec3
    bounds: tuple[Vec3, Vec3] | None = None


@dataclass(frozen=True)
class CircleMotion:
    """
    A circle in the XY plane.

    ``center`` [m], ``radius`` [m], ``speed`` [m/s] (sign = direction, positive
    counter-clockwise seen from above) and ``phase`` [rad] at t = 0.
    """

    type: ClassVar[str] = 'circle'  # noqa: A003 (the scenario key)
    center: Vec3
    radius: float
    speed: float
    phase: float = 0.0


@dataclass(frozen=True)
class Figure8Motion:
    """
    A figure eight in the XY plane.

    x = a sin(th), y = b sin(2 th), th = 2 pi t / period + phase: ``center`` [m], ``size``
    (a, b) half-extents [m], ``period`` [s], ``phase`` [rad].
    """

    type: ClassVar[str] = 'figure8'  # noqa: A003 (the scenario key)
    center: Vec3
    size: tuple[float, float]
    period: float
    phase: float = 0.0


@dataclass(frozen=True)
class WaypointsMotion:
    """
    Straight segments through ``points`` [m] at ``speed`` [m/s].

    ``loop`` closes the path, otherwise the obstacle stops at the last point.
    """

    type: ClassVar[str] = 'waypoints'  # noqa: A003 (the scenario key)
    points: tuple[Vec3, ...]
    speed: float
    loop: bool = True


@dataclass(frozen=True)
class RandomMotion:
    """
    A smooth random walk in the XY plane at constant ``speed`` [m/s] from ``start`` [m].

    The turn rate is an Ornstein-Uhlenbeck process of stationary std ``turn_rate_std``
    [rad/s]; the walk reflects at ``bounds``. Reproducible from the world's seed.
    """

    type: ClassVar[str] = 'random'  # noqa: A003 (the scenario key)
    start: Vec3
    speed: float
    bounds: tuple[Vec3, Vec3]
    turn_rate_std: float


Motion = Union[StaticMotion, LinearMotion, CircleMotion, Figure8Motion, WaypointsMotion,
               RandomMotion]


def _parse_motion(data: Any, path: str) -> Motion:
    data = _mapping(data, path)
    kind = data.get('type')
    if kind == 'static':
        _check_keys(data, path, ('type', 'position'))
        return StaticMotion(_vec3(data['position'], f'{path}.position'))
    if kind == 'linear':
        _check_keys(data, path, ('type', 'start', 'velocity'), ('bounds',))
        start = _vec3(data['start'], f'{path}.start')
        bounds = (_bounds(data['bounds'], f'{path}.bounds')
                  if data.get('bounds') is not None else None)
        if bounds is not None:
            _inside(start, bounds, f'{path}.start')
        return LinearMotion(start, _vec3(data['velocity'], f'{path}.velocity'), bounds)
    if kind == 'circle':
        _check_keys(data, path, ('type', 'center', 'radius', 'speed'), ('phase',))
        return CircleMotion(_vec3(data['center'], f'{path}.center'),
                            _positive(data['radius'], f'{path}.radius'),
                            _number(data['speed'], f'{path}.speed'),
                            _number(data.get('phase', 0.0), f'{path}.phase'))
    if kind == 'figure8':
        _check_keys(data, path, ('type', 'center', 'size', 'period'), ('phase',))
        size = _vector(data['size'], f'{path}.size', 2)
        for index, half_extent in enumerate(size):
            _positive(half_extent, f'{path}.size[{index}]')
        return Figure8Motion(_vec3(data['center'], f'{path}.center'), size,  # type: ignore
                             _positive(data['period'], f'{path}.period'),
                             _number(data.get('phase', 0.0), f'{path}.phase'))
    if kind == 'waypoints':
        _check_keys(data, path, ('type', 'points', 'speed'), ('loop',))
        raw = data['points']
        if isinstance(raw, (str, bytes, Mapping)) or not isinstance(raw, Sequence) or len(
                raw) < 2:
            raise _fail(f'{path}.points', f'expected a list of at least 2 points, got {raw!r}')
        points = tuple(_vec3(point, f'{path}.points[{i}]') for i, point in enumerate(raw))
        return WaypointsMotion(points, _positive(data['speed'], f'{path}.speed'),
                               _bool(data.get('loop', True), f'{path}.loop'))
    if kind == 'random':
        _check_keys(data, path, ('type', 'start', 'speed', 'bounds', 'turn_rate_std'))
        start = _vec3(data['start'], f'{path}.start')
        bounds = _bounds(data['bounds'], f'{path}.bounds')
        _inside(start, bounds, f'{path}.start')
        return RandomMotion(start, _positive(data['speed'], f'{path}.speed'), bounds,
                            _non_negative(data['turn_rate_std'], f'{path}.turn_rate_std'))
    kinds = 'static, linear, circle, figure8, waypoints, random'
    raise _fail(f'{path}.type', f'expected one of {kinds}, got {kind!r}')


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
    data = _mapping(data, path)
    _check_keys(data, path, (), tuple(f.name for f in fields(LidarSpec)))
    merged = {f.name: getattr(defaults, f.name) for f in fields(LidarSpec)}
    merged.update(data)
    fov = _vector(merged['vertical_fov_deg'], f'{path}.vertical_fov_deg', 2)
    if not -90.0 <= fov[0] <= fov[1] <= 90.0:
        raise _fail(f'{path}.vertical_fov_deg',
                    f'expected -90 <= min <= max <= 90, got {list(fov)}')
    spec = LidarSpec(
        range_m=_positive(merged['range_m'], f'{path}.range_m'),
        channels=_positive_int(merged['channels'], f'{path}.channels'),
        vertical_fov_deg=fov,  # type: ignore[arg-type]
        horizontal_samples=_positive_int(merged['horizontal_samples'],
                                         f'{path}.horizontal_samples'),
        rate_hz=_positive(merged['rate_hz'], f'{path}.rate_hz'),
        noise_std_m=_non_negative(merged['noise_std_m'], f'{path}.noise_std_m'),
        self_points=_non_negative_int(merged['self_points'], f'{path}.self_points'))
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
        raise _fail(f'{path}.{key}', f'channels x horizontal_samples = {rays} rays per '
                    f'revolution, more than {MAX_LIDAR_RAYS}')
    if spec.self_points > MAX_LIDAR_RAYS:
        raise _fail(f'{path}.self_points', f'expected at most {MAX_LIDAR_RAYS}, got '
                    f'{spec.self_points}')
    if spec.rate_hz > MAX_LIDAR_RATE_HZ:
        raise _fail(f'{path}.rate_hz', f'expected at most {MAX_LIDAR_RATE_HZ:g} Hz, got '
                    f'{spec.rate_hz:g}')
    if spec.range_m > MAX_LIDAR_RANGE_M:
        raise _fail(f'{path}.range_m', f'expected at most {MAX_LIDAR_RANGE_M:g} m, got '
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
        data = _mapping(data, 'scenario')
        _check_keys(data, '', ('name', 'duration_s', 'ts', 'uav', 'obstacles'),
                    ('seed', 'lidar', 'wind', 'description', 'faults'))
        if not isinstance(data['name'], str) or not data['name']:
            raise _fail('name', f'expected a non-empty string, got {data["name"]!r}')
        seed = data.get('seed')
        if seed is not None:
            seed = _non_negative_int(seed, 'seed')
        uav_data = _mapping(data['uav'], 'uav')
        _check_keys(uav_data, 'uav', ('start', 'goal', 'radius', 'goal_tolerance_m'))
        uav = UavSpec(_vec3(uav_data['start'], 'uav.start'), _vec3(uav_data['goal'], 'uav.goal'),
                      _positive(uav_data['radius'], 'uav.radius'),
                      _positive(uav_data['goal_tolerance_m'], 'uav.goal_tolerance_m'))
        raw_obstacles = data['obstacles']
        if raw_obstacles is None:
            raw_obstacles = []
        if (isinstance(raw_obstacles, (str, bytes, Mapping))
                or not isinstance(raw_obstacles, Sequence)):
            raise _fail('obstacles', f'expected a list, got {raw_obstacles!r}')
        obstacles = tuple(_parse_obstacle(item, f'obstacles[{index}]')
                          for index, item in enumerate(raw_obstacles))
        lidar_defaults = lidar_defaults or LidarSpec()
        lidar = (_parse_lidar(data['lidar'], 'lidar', lidar_defaults)
                 if data.get('lidar') is not None else lidar_defaults)
        wind = WindSpec()
        if data.get('wind') is not None:
            wind_data = _mapping(data['wind'], 'wind')
            _check_keys(wind_data, 'wind', (), ('mean', 'gust_std'))
            wind = WindSpec(_vec3(wind_data.get('mean', (0.0, 0.0, 0.0)), 'wind.mean'),
                            _non_negative(wind_data.get('gust_std', 0.0), 'wind.gust_std'))
            for key, value in (('mean', math.hypot(*wind.mean)), ('gust_std', wind.gust_std)):
                if value > MAX_WIND_M_S:
                    raise _fail(f'wind.{key}', f'{value:g} m/s exceeds {MAX_WIND_M_S:g} m/s')
        if lidar is lidar_defaults:
            check_lidar_bounds(lidar, 'lidar')
        faults = (FaultSpec.from_dict(data['faults'], 'faults')
                  if data.get('faults') is not None else NO_FAULTS)
        _check_mission(uav, obstacles)
        duration = _positive(data['duration_s'], 'duration_s')
        if duration > MAX_DURATION_S:
            raise _fail('duration_s', f'expected at most {MAX_DURATION_S:g} s, got {duration:g}')
        return cls(name=data['name'], duration_s=duration,
                   ts=_positive(data['ts'], 'ts'), uav=uav, obstacles=obstacles, lidar=lidar,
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
            raise _fail(f'uav.{key}', f'{list(point)} is farther than {MAX_COORDINATE_M:g} m '
                        f'from the origin on an axis')
        if point[2] - uav.radius < 0.0:
            raise _fail(f'uav.{key}', f'{list(point)} puts the UAV sphere (radius '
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
            raise _fail(f'uav.{key}', f'{list(point)} is inside obstacles[{index}] at t = 0 '
                        f'(surface distance {distances[inside[0]]:.3f} m < UAV radius '
                        f'{uav.radius:g} m)')


def _speed_bound(motion: Motion, path: str) -> None:
    """Raise ValueError naming the key when the motion's top speed is not physical."""
    if isinstance(motion, LinearMotion):
        speed, key = math.hypot(*motion.velocity), 'velocity'
    elif isinstance(motion, (CircleMotion, WaypointsMotion, RandomMotion)):
        speed, key = abs(motion.speed), 'speed'
    elif isinstance(motion, Figure8Motion):
        a_m, b_m = motion.size
        speed, key = 2.0 * math.pi / motion.period * math.hypot(a_m, 2.0 * b_m), 'period'
    else:
        return
    if speed > MAX_OBSTACLE_SPEED_M_S:
        raise _fail(f'{path}.{key}', f'top speed {speed:g} m/s exceeds '
                    f'{MAX_OBSTACLE_SPEED_M_S:g} m/s')


def _parse_obstacle(data: Any, path: str) -> ObstacleSpec:
    data = _mapping(data, path)
    _check_keys(data, path, ('shape', 'radius', 'motion'), ('height',))
    shape = data['shape']
    if shape not in SHAPES:
        raise _fail(f'{path}.shape', f'expected one of {", ".join(SHAPES)}, got {shape!r}')
    radius = _positive(data['radius'], f'{path}.radius')
    height = None
    if shape == 'cylinder':
        if 'height' not in data:
            raise _fail(f'{path}.height', 'missing required key (cylinders need a height)')
        height = _positive(data['height'], f'{path}.height')
    motion = _parse_motion(data['motion'], f'{path}.motion')
    _speed_bound(motion, f'{path}.motion')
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
