"""
Noise-free obstacle trajectories for the prediction benchmark, and their noisy sampling.

Every trajectory is a frozen dataclass with a ``name`` (built from its parameters unless given)
and a method ``position(t)`` that maps times [s], shape (M,), to positions [m], shape (M, 3),
in a fixed world frame (x, y horizontal, z up).  The families follow section 2 of the project's
calibration study (``prediction-calibration.md``):

* :class:`Circle` - uniform motion on a circle in a horizontal plane;
* :class:`Gerono` - figure-eight x = a sin s, y = a sin s cos s, with s(t) linear in time so
  that the mean arc-length speed over a period is the requested speed;
* :class:`Bernoulli` - lemniscate x = a cos s / (1 + sin^2 s), y = a sin s cos s / (1 + sin^2 s),
  with s(t) linear in the same way;
* :class:`Line` - constant velocity along a 3-D direction;
* :class:`AcceleratingLine` - constant acceleration along a 3-D direction;
* :class:`Helix` - uniform circular motion with a constant climb rate;
* :class:`SmoothRandomPath` - horizontal speed and turn rate are Ornstein-Uhlenbeck processes
  (reproducible from a seed), integrated on a fine grid and interpolated; the altitude is a
  slow sinusoid.

:func:`sample` turns a trajectory into a sampled run with iid Gaussian measurement noise.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import lfilter

__all__ = [
    'AcceleratingLine',
    'Bernoulli',
    'Circle',
    'Gerono',
    'Helix',
    'Line',
    'SmoothRandomPath',
    'Trajectory',
    'sample',
]

DEFAULT_CENTER_M: tuple[float, float, float] = (1.0, -0.5, 1.5)
"""Centre of the closed curves [m] (the study's circle centre, at 1.5 m altitude)."""

_ARC_LENGTH_SAMPLES = 200_001
"""Points of the polyline that approximates one period of a figure-eight for its arc length."""


def _times(t: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Return ``t`` as a 1-D float array [s]."""
    times = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if times.ndim != 1:
        raise ValueError(f't must be a scalar or have shape (M,), got shape {times.shape}')
    return times


def _unit(direction: tuple[float, float, float]) -> NDArray[np.float64]:
    """Return ``direction`` normalised to unit length."""
    vector = np.asarray(direction, dtype=np.float64)
    norm = float(np.linalg.norm(vector))
    if vector.shape != (3,) or not norm > 0.0:
        raise ValueError(f'direction must be a non-zero 3-vector, got {direction}')
    return vector / norm


def _name(self: object, text: str) -> None:
    """Set the ``name`` field of a frozen dataclass to ``text`` unless one was given."""
    if not getattr(self, 'name'):
        object.__setattr__(self, 'name', text)


@dataclass(frozen=True)
class Circle:
    """
    Uniform motion on a horizontal circle.

    Attributes
    ----------
    radius_m : float
        Radius [m].
    speed_m_s : float
        Constant speed along the circle [m/s]; positive is counter-clockwise seen from above.
    center_m : tuple of float
        Centre (x, y, z) [m]; z is the constant altitude.
    phase_rad : float
        Polar angle of the position at t = 0 [rad].
    name : str
        Label; built from the parameters when empty.

    """

    radius_m: float = 3.0
    speed_m_s: float = 1.0
    center_m: tuple[float, float, float] = DEFAULT_CENTER_M
    phase_rad: float = 0.0
    name: str = ''

    def __post_init__(self) -> None:
        if not self.radius_m > 0.0:
            raise ValueError(f'radius_m must be > 0, got {self.radius_m}')
        _name(self, f'circle R={self.radius_m:g} v={self.speed_m_s:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        angle = self.phase_rad + self.speed_m_s / self.radius_m * _times(t)
        cx, cy, cz = self.center_m
        return np.column_stack([
            cx + self.radius_m * np.cos(angle),
            cy + self.radius_m * np.sin(angle),
            np.full_like(angle, cz),
        ])


@dataclass(frozen=True)
class _Figure8(ABC):
    """
    Planar closed curve (x(s), y(s)), 2 pi periodic, traversed with s linear in time.

    The parameter rate is chosen so that one period of length L takes L / v seconds, i.e. the
    mean arc-length speed is ``mean_speed_m_s``; the instantaneous speed varies along the curve.
    Subclasses define :meth:`_shape` for a unit half-size.
    """

    half_size_m: float = 3.0
    mean_speed_m_s: float = 1.0
    center_m: tuple[float, float, float] = DEFAULT_CENTER_M
    phase_rad: float = 0.0
    name: str = ''

    family: ClassVar[str] = 'figure-eight'

    def __post_init__(self) -> None:
        if not self.half_size_m > 0.0:
            raise ValueError(f'half_size_m must be > 0, got {self.half_size_m}')
        _name(self, f'{self.family} a={self.half_size_m:g} v={self.mean_speed_m_s:g}')

    @staticmethod
    @abstractmethod
    def _shape(s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Curve of unit half-size at parameter values ``s`` [rad]: (x, y), each shape (M,)."""

    @cached_property
    def period_length_m(self) -> float:
        """Arc length of one period [m], from a fine polyline."""
        x, y = self._shape(np.linspace(0.0, 2.0 * np.pi, _ARC_LENGTH_SAMPLES))
        return self.half_size_m * float(np.sum(np.hypot(np.diff(x), np.diff(y))))

    @property
    def parameter_rate_rad_s(self) -> float:
        """Rate ds/dt [rad/s] that gives the requested mean speed."""
        return 2.0 * np.pi * self.mean_speed_m_s / self.period_length_m

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        x, y = self._shape(self.phase_rad + self.parameter_rate_rad_s * _times(t))
        cx, cy, cz = self.center_m
        return np.column_stack([
            cx + self.half_size_m * x,
            cy + self.half_size_m * y,
            np.full_like(x, cz),
        ])


@dataclass(frozen=True)
class Gerono(_Figure8):
    """
    Lemniscate of Gerono x = a sin s, y = a sin s cos s (a figure-eight 2a wide, a high).

    Attributes
    ----------
    half_size_m : float
        Half-width ``a`` [m].
    mean_speed_m_s : float
        Mean speed along the curve over one period [m/s].
    center_m : tuple of float
        Centre (x, y, z) [m]; z is the constant altitude.
    phase_rad : float
        Curve parameter s at t = 0 [rad].
    name : str
        Label; built from the parameters when empty.

    """

    family: ClassVar[str] = 'gerono'

    @staticmethod
    def _shape(s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return np.sin(s), np.sin(s) * np.cos(s)


@dataclass(frozen=True)
class Bernoulli(_Figure8):
    """
    Lemniscate of Bernoulli x = a cos s / (1 + sin^2 s), y = a sin s cos s / (1 + sin^2 s).

    Attributes
    ----------
    half_size_m : float
        Half-width ``a`` [m].
    mean_speed_m_s : float
        Mean speed along the curve over one period [m/s].
    center_m : tuple of float
        Centre (x, y, z) [m]; z is the constant altitude.
    phase_rad : float
        Curve parameter s at t = 0 [rad].
    name : str
        Label; built from the parameters when empty.

    """

    family: ClassVar[str] = 'bernoulli'

    @staticmethod
    def _shape(s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        denominator = 1.0 + np.sin(s) ** 2
        return np.cos(s) / denominator, np.sin(s) * np.cos(s) / denominator


@dataclass(frozen=True)
class Line:
    """
    Constant-velocity straight line.

    Attributes
    ----------
    speed_m_s : float
        Speed [m/s].
    direction : tuple of float
        Direction of motion (any non-zero length).
    start_m : tuple of float
        Position at t = 0 [m].
    name : str
        Label; built from the parameters when empty.

    """

    speed_m_s: float = 1.0
    direction: tuple[float, float, float] = (0.8, 0.59, 0.1)
    start_m: tuple[float, float, float] = (-10.0, -5.0, 1.0)
    name: str = ''

    def __post_init__(self) -> None:
        _unit(self.direction)
        _name(self, f'line v={self.speed_m_s:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        distance_m = self.speed_m_s * _times(t)
        return np.asarray(self.start_m) + distance_m[:, np.newaxis] * _unit(self.direction)


@dataclass(frozen=True)
class AcceleratingLine:
    """
    Straight line with constant acceleration along the direction of motion.

    Attributes
    ----------
    initial_speed_m_s : float
        Speed at t = 0 [m/s].
    acceleration_m_s2 : float
        Constant acceleration along ``direction`` [m/s^2].
    direction : tuple of float
        Direction of motion (any non-zero length).
    start_m : tuple of float
        Position at t = 0 [m].
    name : str
        Label; built from the parameters when empty.

    """

    initial_speed_m_s: float = 0.5
    acceleration_m_s2: float = 0.02
    direction: tuple[float, float, float] = (0.8, 0.59, 0.1)
    start_m: tuple[float, float, float] = (-10.0, -5.0, 1.0)
    name: str = ''

    def __post_init__(self) -> None:
        _unit(self.direction)
        _name(self, f'accel-line v0={self.initial_speed_m_s:g} a={self.acceleration_m_s2:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        times = _times(t)
        distance_m = self.initial_speed_m_s * times + 0.5 * self.acceleration_m_s2 * times**2
        return np.asarray(self.start_m) + distance_m[:, np.newaxis] * _unit(self.direction)


@dataclass(frozen=True)
class Helix:
    """
    Uniform circular motion in x-y with a constant climb rate in z.

    Attributes
    ----------
    radius_m : float
        Radius of the horizontal circle [m].
    speed_m_s : float
        Horizontal speed along the circle [m/s] (the 3-D speed is
        sqrt(speed_m_s^2 + climb_rate_m_s^2)).
    climb_rate_m_s : float
        Vertical speed [m/s].
    center_m : tuple of float
        Centre of the circle and altitude at t = 0 (x, y, z) [m].
    phase_rad : float
        Polar angle at t = 0 [rad].
    name : str
        Label; built from the parameters when empty.

    """

    radius_m: float = 3.0
    speed_m_s: float = 1.0
    climb_rate_m_s: float = 0.2
    center_m: tuple[float, float, float] = (1.0, -0.5, 1.0)
    phase_rad: float = 0.0
    name: str = ''

    def __post_init__(self) -> None:
        if not self.radius_m > 0.0:
            raise ValueError(f'radius_m must be > 0, got {self.radius_m}')
        _name(self, f'helix R={self.radius_m:g} v={self.speed_m_s:g} '
                    f'climb={self.climb_rate_m_s:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        times = _times(t)
        angle = self.phase_rad + self.speed_m_s / self.radius_m * times
        cx, cy, cz = self.center_m
        return np.column_stack([
            cx + self.radius_m * np.cos(angle),
            cy + self.radius_m * np.sin(angle),
            cz + self.climb_rate_m_s * times,
        ])


@dataclass(frozen=True)
class SmoothRandomPath:
    """
    Smooth random horizontal path: OU turn rate and OU speed, with a sinusoidal altitude.

    The turn rate is an Ornstein-Uhlenbeck process (time constant ``turn_rate_tau_s``,
    stationary standard deviation ``turn_rate_std_rad_s``); the speed is
    ``mean_speed_m_s * max(1 + u, min_speed_fraction)`` with ``u`` an OU process of standard
    deviation ``speed_std_fraction``.  Both start from their stationary distribution and are
    drawn exactly on a grid of ``grid_step_s`` from ``numpy.random.default_rng(seed)``; heading
    and position are integrated with the trapezoidal rule and interpolated by cubic splines.
    The altitude is ``altitude_m + altitude_amplitude_m * sin(2 pi t / altitude_period_s)``.

    Attributes
    ----------
    seed : int
        Seed of the random draws; equal seeds give identical paths.
    mean_speed_m_s : float
        Nominal horizontal speed [m/s] (the speed before the lower bound is applied).
    turn_rate_tau_s, turn_rate_std_rad_s : float
        OU time constant [s] and standard deviation [rad/s] of the turn rate.
    speed_tau_s, speed_std_fraction : float
        OU time constant [s] and relative standard deviation of the speed.
    min_speed_fraction : float
        Lower bound of the speed as a fraction of ``mean_speed_m_s``.
    altitude_m, altitude_amplitude_m, altitude_period_s : float
        Mean altitude [m], amplitude [m] and period [s] of the altitude sinusoid.
    start_xy_m : tuple of float
        Horizontal position at t = 0 [m].
    duration_s : float
        The path is defined on [0, duration_s] [s].
    grid_step_s : float
        Integration grid step [s].
    name : str
        Label; built from the parameters when empty.

    """

    seed: int = 0
    mean_speed_m_s: float = 1.0
    turn_rate_tau_s: float = 3.0
    turn_rate_std_rad_s: float = 0.5
    speed_tau_s: float = 5.0
    speed_std_fraction: float = 0.3
    min_speed_fraction: float = 0.3
    altitude_m: float = 1.5
    altitude_amplitude_m: float = 0.5
    altitude_period_s: float = 40.0
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    duration_s: float = 300.0
    grid_step_s: float = 0.01
    name: str = ''

    def __post_init__(self) -> None:
        if not (self.duration_s > 0.0 and self.grid_step_s > 0.0):
            raise ValueError('duration_s and grid_step_s must be > 0')
        _name(self, f'random seed={self.seed}')

    @cached_property
    def _spline(self) -> CubicSpline:
        """Cubic spline of the horizontal position [m] over the integration grid [s]."""
        rng = np.random.default_rng(self.seed)
        n_grid = int(np.ceil(self.duration_s / self.grid_step_s)) + 1
        grid_s = self.grid_step_s * np.arange(n_grid)
        turn_rate = _ornstein_uhlenbeck(
            rng, n_grid, self.grid_step_s, self.turn_rate_tau_s, self.turn_rate_std_rad_s)
        speed_fraction = 1.0 + _ornstein_uhlenbeck(
            rng, n_grid, self.grid_step_s, self.speed_tau_s, self.speed_std_fraction)
        speed = self.mean_speed_m_s * np.maximum(speed_fraction, self.min_speed_fraction)
        heading = _cumulative_trapezoid(turn_rate, self.grid_step_s)
        xy = np.column_stack([
            self.start_xy_m[0] + _cumulative_trapezoid(speed * np.cos(heading),
                                                       self.grid_step_s),
            self.start_xy_m[1] + _cumulative_trapezoid(speed * np.sin(heading),
                                                       self.grid_step_s),
        ])
        return CubicSpline(grid_s, xy, axis=0)

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """
        Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,).

        Raises ValueError if a time lies outside [0, duration_s].
        """
        times = _times(t)
        if times.size and (times.min() < 0.0 or times.max() > self.duration_s):
            raise ValueError(f'{self.name} is defined on [0, {self.duration_s}] s only')
        altitude = self.altitude_m + self.altitude_amplitude_m * np.sin(
            2.0 * np.pi * times / self.altitude_period_s)
        return np.column_stack([self._spline(times), altitude])


def _ornstein_uhlenbeck(
    rng: np.random.Generator, n: int, dt_s: float, tau_s: float, std: float,
) -> NDArray[np.float64]:
    """Zero-mean OU process sampled exactly every ``dt_s``, started stationary: shape (n,)."""
    decay = np.exp(-dt_s / tau_s)
    innovations = rng.standard_normal(n) * std
    innovations[1:] *= np.sqrt(1.0 - decay**2)
    return lfilter([1.0], [1.0, -decay], innovations)


def _cumulative_trapezoid(rate: NDArray[np.float64], dt_s: float) -> NDArray[np.float64]:
    """Integral of ``rate`` sampled every ``dt_s`` from the first sample: shape (n,)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * dt_s * (rate[1:] + rate[:-1]))])


Trajectory = Circle | Gerono | Bernoulli | Line | AcceleratingLine | Helix | SmoothRandomPath
"""Any trajectory of this module."""


def sample(
    traj: Trajectory,
    duration_s: float,
    ts: float,
    noise_std_m: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """
    Sample a trajectory every ``ts`` seconds and add iid Gaussian noise per axis.

    Parameters
    ----------
    traj : Trajectory
        Any object with ``position(t) -> (M, 3)``.
    duration_s : float
        Run length [s]; the samples are t = 0, ts, ..., round(duration_s / ts) * ts.
    ts : float
        Sample period [s].
    noise_std_m : float
        Standard deviation of the measurement noise on each axis [m] (>= 0).
    rng : numpy.random.Generator
        Source of the noise.

    Returns
    -------
    t : ndarray, shape (M,)
        Sample times [s].
    truth : ndarray, shape (M, 3)
        Noise-free positions [m].
    measured : ndarray, shape (M, 3)
        ``truth`` plus the noise [m].

    """
    if not ts > 0.0 or not duration_s >= 0.0 or not noise_std_m >= 0.0:
        raise ValueError('need ts > 0, duration_s >= 0 and noise_std_m >= 0')
    t = ts * np.arange(int(round(duration_s / ts)) + 1)
    truth = traj.position(t)
    measured = truth + rng.normal(0.0, noise_std_m, size=truth.shape)
    return t, truth, measured
