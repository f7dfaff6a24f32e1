"""
The analytic trajectories of the prediction benchmark: circles, figure-eights, lines, helices.

Each is a frozen dataclass with a ``name`` (built from its parameters unless given) and a method
``position(t)`` that maps times [s], shape (M,), to positions [m], shape (M, 3), in a fixed world
frame (x, y horizontal, z up).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

DEFAULT_CENTER_M: tuple[float, float, float] = (1.0, -0.5, 1.5)
"""Centre of the closed curves [m] (the study's circle centre, at 1.5 m altitude)."""

_ARC_LENGTH_SAMPLES = 200_001
"""Points of the polyline that approximates one period of a figure-eight for its arc length."""


def as_times(t: NDArray[np.float64] | float) -> NDArray[np.float64]:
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


def default_name(self: object, text: str) -> None:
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
        default_name(self, f'circle R={self.radius_m:g} v={self.speed_m_s:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        angle = self.phase_rad + self.speed_m_s / self.radius_m * as_times(t)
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
        default_name(self, f'{self.family} a={self.half_size_m:g} v={self.mean_speed_m_s:g}')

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
        x, y = self._shape(self.phase_rad + self.parameter_rate_rad_s * as_times(t))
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
        default_name(self, f'line v={self.speed_m_s:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        distance_m = self.speed_m_s * as_times(t)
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
        default_name(self, f'accel-line v0={self.initial_speed_m_s:g} '
                           f'a={self.acceleration_m_s2:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        times = as_times(t)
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
        default_name(self, f'helix R={self.radius_m:g} v={self.speed_m_s:g} '
                           f'climb={self.climb_rate_m_s:g}')

    def position(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the positions [m], shape (M, 3), at times ``t`` [s], shape (M,)."""
        times = as_times(t)
        angle = self.phase_rad + self.speed_m_s / self.radius_m * times
        cx, cy, cz = self.center_m
        return np.column_stack([
            cx + self.radius_m * np.cos(angle),
            cy + self.radius_m * np.sin(angle),
            cz + self.climb_rate_m_s * times,
        ])
