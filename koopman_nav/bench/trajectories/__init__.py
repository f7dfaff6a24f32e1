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

from koopman_nav.bench.trajectories.curves import (AcceleratingLine, Bernoulli, Circle, Gerono,
                                                   Helix, Line)
from koopman_nav.bench.trajectories.random_path import SmoothRandomPath
import numpy as np
from numpy.typing import NDArray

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
