"""
The obstacles' motion specs of a scenario file: frozen dataclasses and their parser.

Each spec mirrors one ``motion:`` section of ``config/scenarios/*.yaml`` (its ``type`` key
selects the class); :mod:`koopman_nav.sim.motion` turns a spec into a motion law. Every
validation error names the key path, e.g. ``obstacles[2].motion.radius: expected a positive
number, got -1``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
import math
from typing import Any, ClassVar, Union

from koopman_nav.validation import (boolean, check_keys, finite, key_error, mapping,
                                    non_negative_number, positive, vector)

Vec3 = tuple[float, float, float]
MAX_OBSTACLE_SPEED_M_S = 30.0  # [m/s] fastest obstacle (twice the predictors' max_speed_m_s)


def parse_vec3(value: Any, path: str) -> Vec3:
    """Return a list of 3 finite numbers as a tuple."""
    return vector(value, path, 3)  # type: ignore[return-value]


def _bounds(value: Any, path: str) -> tuple[Vec3, Vec3]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or len(
            value) != 2:
        raise key_error(path, f'expected [[xmin, ymin, zmin], [xmax, ymax, zmax]], got {value!r}')
    low, high = parse_vec3(value[0], f'{path}[0]'), parse_vec3(value[1], f'{path}[1]')
    for axis, (lo, hi) in enumerate(zip(low, high)):
        if lo > hi:
            raise key_error(f'{path}', f'min > max on axis {"xyz"[axis]} ({lo} > {hi})')
    return low, high


def _inside(point: Vec3, bounds: tuple[Vec3, Vec3], path: str) -> None:
    low, high = bounds
    if any(p < lo or p > hi for p, lo, hi in zip(point, low, high)):
        raise key_error(path, f'{list(point)} lies outside the bounds {[list(low), list(high)]}')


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


def parse_motion(data: Any, path: str) -> Motion:
    data = mapping(data, path)
    kind = data.get('type')
    if kind == 'static':
        check_keys(data, path, ('type', 'position'))
        return StaticMotion(parse_vec3(data['position'], f'{path}.position'))
    if kind == 'linear':
        check_keys(data, path, ('type', 'start', 'velocity'), ('bounds',))
        start = parse_vec3(data['start'], f'{path}.start')
        bounds = (_bounds(data['bounds'], f'{path}.bounds')
                  if data.get('bounds') is not None else None)
        if bounds is not None:
            _inside(start, bounds, f'{path}.start')
        return LinearMotion(start, parse_vec3(data['velocity'], f'{path}.velocity'), bounds)
    if kind == 'circle':
        check_keys(data, path, ('type', 'center', 'radius', 'speed'), ('phase',))
        return CircleMotion(parse_vec3(data['center'], f'{path}.center'),
                            positive(data['radius'], f'{path}.radius'),
                            finite(data['speed'], f'{path}.speed'),
                            finite(data.get('phase', 0.0), f'{path}.phase'))
    if kind == 'figure8':
        check_keys(data, path, ('type', 'center', 'size', 'period'), ('phase',))
        size = vector(data['size'], f'{path}.size', 2)
        for index, half_extent in enumerate(size):
            positive(half_extent, f'{path}.size[{index}]')
        return Figure8Motion(parse_vec3(data['center'], f'{path}.center'), size,  # type: ignore
                             positive(data['period'], f'{path}.period'),
                             finite(data.get('phase', 0.0), f'{path}.phase'))
    if kind == 'waypoints':
        check_keys(data, path, ('type', 'points', 'speed'), ('loop',))
        raw = data['points']
        if isinstance(raw, (str, bytes, Mapping)) or not isinstance(raw, Sequence) or len(
                raw) < 2:
            raise key_error(f'{path}.points', f'expected a list of at least 2 points, got {raw!r}')
        points = tuple(parse_vec3(point, f'{path}.points[{i}]') for i, point in enumerate(raw))
        return WaypointsMotion(points, positive(data['speed'], f'{path}.speed'),
                               boolean(data.get('loop', True), f'{path}.loop'))
    if kind == 'random':
        check_keys(data, path, ('type', 'start', 'speed', 'bounds', 'turn_rate_std'))
        start = parse_vec3(data['start'], f'{path}.start')
        bounds = _bounds(data['bounds'], f'{path}.bounds')
        _inside(start, bounds, f'{path}.start')
        return RandomMotion(start, positive(data['speed'], f'{path}.speed'), bounds,
                            non_negative_number(data['turn_rate_std'], f'{path}.turn_rate_std'))
    kinds = 'static, linear, circle, figure8, waypoints, random'
    raise key_error(f'{path}.type', f'expected one of {kinds}, got {kind!r}')


def check_speed(motion: Motion, path: str) -> None:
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
        raise key_error(f'{path}.{key}', f'top speed {speed:g} m/s exceeds '
                        f'{MAX_OBSTACLE_SPEED_M_S:g} m/s')
