"""
A smooth random horizontal path for the prediction benchmark, reproducible from a seed.

Horizontal speed and turn rate are Ornstein-Uhlenbeck processes, integrated on a fine grid and
interpolated; the altitude is a slow sinusoid.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from koopman_nav.bench.trajectories.curves import as_times, default_name
import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import lfilter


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
        default_name(self, f'random seed={self.seed}')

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
        times = as_times(t)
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
