"""
Obstacle motion laws: position and velocity of each scenario motion as a function of time.

Every law is evaluated at an absolute time ``t`` [s], so the obstacles do not depend on how the
world is stepped. The analytic laws (static, linear with reflecting bounds, circle, figure8,
waypoints) are closed forms vectorised over the axes; the random walk integrates its turn rate
on a fixed grid from a seeded generator, so it is reproducible and also step-size independent.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math

from koopman_nav.sim.motion_specs import (CircleMotion, Figure8Motion, LinearMotion, Motion,
                                          RandomMotion, StaticMotion, WaypointsMotion)
import numpy as np
from numpy.typing import NDArray

RANDOM_GRID_S = 0.05  # [s] integration step of the random walk
RANDOM_TURN_CORRELATION_S = 2.0  # [s] correlation time of the random walk's turn rate

State = tuple[NDArray[np.float64], NDArray[np.float64]]


class MotionLaw(ABC):
    """Base class: ``state(t)`` returns (position (3,) [m], velocity (3,) [m/s]) at t [s]."""

    @abstractmethod
    def state(self, time_s: float) -> State:
        """Position (3,) [m] and velocity (3,) [m/s] at ``time_s`` [s]."""


class StaticLaw(MotionLaw):
    """A fixed position."""

    def __init__(self, spec: StaticMotion) -> None:
        self._position = np.asarray(spec.position, dtype=float)

    def state(self, time_s: float) -> State:
        """Position (3,) [m] and zero velocity."""
        return self._position.copy(), np.zeros(3)


def reflect(start: NDArray[np.float64], velocity: NDArray[np.float64], low: NDArray[np.float64],
            high: NDArray[np.float64], time_s: float) -> State:
    """
    Constant-velocity motion reflected between ``low`` and ``high`` on each axis.

    Args:
    ----
    start, velocity, low, high: (3,) start [m], velocity [m/s] and bounds [m]; low <= start
        <= high. An axis with low == high stays there.
    time_s: time since the start [s].

    Returns
    -------
    position (3,) [m] and velocity (3,) [m/s]: a triangle wave per axis.

    """
    span = high - low
    moving = span > 0
    safe_span = np.where(moving, span, 1.0)
    unfolded = np.mod(start - low + velocity * time_s, 2.0 * safe_span)
    backward = unfolded > safe_span
    position = np.where(moving, low + np.where(backward, 2.0 * safe_span - unfolded, unfolded),
                        start)
    out_velocity = np.where(moving, np.where(backward, -velocity, velocity), 0.0)
    return position, out_velocity


class LinearLaw(MotionLaw):
    """Constant velocity, reflecting at optional bounds."""

    def __init__(self, spec: LinearMotion) -> None:
        self._start = np.asarray(spec.start, dtype=float)
        self._velocity = np.asarray(spec.velocity, dtype=float)
        self._bounds = (None if spec.bounds is None
                        else (np.asarray(spec.bounds[0], float), np.asarray(spec.bounds[1],
                                                                            float)))

    def state(self, time_s: float) -> State:
        """Position (3,) [m] and velocity (3,) [m/s] at ``time_s`` [s]."""
        if self._bounds is None:
            return self._start + self._velocity * time_s, self._velocity.copy()
        return reflect(self._start, self._velocity, *self._bounds, time_s)


class CircleLaw(MotionLaw):
    """A horizontal circle at constant signed speed."""

    def __init__(self, spec: CircleMotion) -> None:
        self._center = np.asarray(spec.center, dtype=float)
        self._radius_m = spec.radius
        self._rate_rad_s = spec.speed / spec.radius
        self._phase_rad = spec.phase

    def state(self, time_s: float) -> State:
        """Position (3,) [m] and velocity (3,) [m/s] at ``time_s`` [s]."""
        angle = self._phase_rad + self._rate_rad_s * time_s
        cos, sin = math.cos(angle), math.sin(angle)
        position = self._center + self._radius_m * np.array([cos, sin, 0.0])
        velocity = self._radius_m * self._rate_rad_s * np.array([-sin, cos, 0.0])
        return position, velocity


class Figure8Law(MotionLaw):
    """x = a sin(th), y = b sin(2 th), th = 2 pi t / period + phase, in the XY plane."""

    def __init__(self, spec: Figure8Motion) -> None:
        self._center = np.asarray(spec.center, dtype=float)
        self._a_m, self._b_m = spec.size
        self._rate_rad_s = 2.0 * math.pi / spec.period
        self._phase_rad = spec.phase

    def state(self, time_s: float) -> State:
        """Position (3,) [m] and velocity (3,) [m/s] at ``time_s`` [s]."""
        angle = self._phase_rad + self._rate_rad_s * time_s
        position = self._center + np.array([self._a_m * math.sin(angle),
                                            self._b_m * math.sin(2.0 * angle), 0.0])
        velocity = self._rate_rad_s * np.array([self._a_m * math.cos(angle),
                                                2.0 * self._b_m * math.cos(2.0 * angle), 0.0])
        return position, velocity


class WaypointsLaw(MotionLaw):
    """Straight segments through the points at constant speed; closed when looping."""

    def __init__(self, spec: WaypointsMotion) -> None:
        points = np.asarray(spec.points, dtype=float)
        if spec.loop:
            points = np.vstack([points, points[:1]])
        self._points = points
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        self._cumulative_m = np.concatenate([[0.0], np.cumsum(lengths)])
        self._lengths_m = lengths
        self._speed_m_s = spec.speed
        self._loop = spec.loop

    def state(self, time_s: float) -> State:
        """Position (3,) [m] and velocity (3,) [m/s] at ``time_s`` [s]."""
        total_m = self._cumulative_m[-1]
        if total_m <= 0.0:
            return self._points[0].copy(), np.zeros(3)
        arc_m = self._speed_m_s * time_s
        if self._loop:
            arc_m = arc_m % total_m
        elif arc_m >= total_m:
            return self._points[-1].copy(), np.zeros(3)
        segment = int(np.searchsorted(self._cumulative_m, arc_m, side='right')) - 1
        segment = min(max(segment, 0), len(self._lengths_m) - 1)
        while self._lengths_m[segment] <= 0.0:  # skip repeated points
            segment = (segment + 1) % len(self._lengths_m)
        delta = self._points[segment + 1] - self._points[segment]
        direction = delta / self._lengths_m[segment]
        along_m = arc_m - self._cumulative_m[segment]
        return self._points[segment] + direction * along_m, direction * self._speed_m_s


class RandomLaw(MotionLaw):
    """
    A smooth horizontal random walk at constant speed, reflecting at its bounds.

    The turn rate is an Ornstein-Uhlenbeck process (stationary std ``turn_rate_std``,
    correlation time RANDOM_TURN_CORRELATION_S) sampled on a RANDOM_GRID_S grid; the heading
    integrates it. States between grid points are interpolated linearly. Time must not run
    backwards past the last grid point computed (the walk is generated forward, on demand).
    """

    def __init__(self, spec: RandomMotion, rng: np.random.Generator) -> None:
        self._rng = rng
        self._speed_m_s = spec.speed
        self._low = np.asarray(spec.bounds[0], dtype=float)
        self._high = np.asarray(spec.bounds[1], dtype=float)
        self._decay = math.exp(-RANDOM_GRID_S / RANDOM_TURN_CORRELATION_S)
        self._kick_rad_s = spec.turn_rate_std * math.sqrt(1.0 - self._decay ** 2)
        self._turn_rad_s = spec.turn_rate_std * float(rng.standard_normal())
        heading = float(rng.uniform(-math.pi, math.pi))
        start = np.asarray(spec.start, dtype=float)
        self._positions = [start]
        self._heading_rad = heading

    def _extend(self) -> None:
        position = self._positions[-1]
        heading = self._heading_rad + self._turn_rad_s * RANDOM_GRID_S
        self._turn_rad_s = (self._decay * self._turn_rad_s
                            + self._kick_rad_s * float(self._rng.standard_normal()))
        direction = np.array([math.cos(heading), math.sin(heading), 0.0])
        new = position + self._speed_m_s * RANDOM_GRID_S * direction
        for axis, flip in ((0, lambda h: math.pi - h), (1, lambda h: -h)):
            if new[axis] < self._low[axis] or new[axis] > self._high[axis]:
                heading = flip(heading)
                new[axis] = float(np.clip(2.0 * np.clip(new[axis], self._low[axis],
                                                        self._high[axis]) - new[axis],
                                          self._low[axis], self._high[axis]))
        new[2] = float(np.clip(new[2], self._low[2], self._high[2]))
        self._heading_rad = heading
        self._positions.append(new)

    def state(self, time_s: float) -> State:
        """Position (3,) [m] and velocity (3,) [m/s] at ``time_s`` [s] >= 0."""
        grid = max(time_s, 0.0) / RANDOM_GRID_S
        index = int(math.floor(grid))
        while len(self._positions) < index + 2:
            self._extend()
        weight = grid - index
        position = (1.0 - weight) * self._positions[index] + weight * self._positions[index + 1]
        velocity = (self._positions[index + 1] - self._positions[index]) / RANDOM_GRID_S
        return position, velocity


def make_motion(spec: Motion, rng: np.random.Generator) -> MotionLaw:
    """Build the motion law of a scenario motion spec; ``rng`` seeds the random walk only."""
    if isinstance(spec, StaticMotion):
        return StaticLaw(spec)
    if isinstance(spec, LinearMotion):
        return LinearLaw(spec)
    if isinstance(spec, CircleMotion):
        return CircleLaw(spec)
    if isinstance(spec, Figure8Motion):
        return Figure8Law(spec)
    if isinstance(spec, WaypointsMotion):
        return WaypointsLaw(spec)
    if isinstance(spec, RandomMotion):
        return RandomLaw(spec, rng)
    raise TypeError(f'unknown motion spec {type(spec).__name__}')
