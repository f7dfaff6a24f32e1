"""
Gaussian-process position forecast, the baseline the Koopman predictor is compared against.

This follows the Gaussian-process obstacle-motion predictor of Olcay et al. 2024 (reference
``olcay2024dynamic`` of Bueno et al., "Koopman-Based Dynamic Environment Prediction for Safe UAV
Navigation"), in the form Bueno et al. compare against in their Table I: one independent
Gaussian-process regression per Cartesian axis of position against time, kernel
``C * RBF + White``, hyper-parameters re-optimised at every call, and the predictive mean used
as the forecast.

Time is measured relative to the last sample (t = 0 at the newest position), so the forecast
points are +ts, +2 ts, ..., +steps * ts.  The fit is deterministic (``random_state=0``).
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import NDArray
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, RBF, WhiteKernel

__all__ = ['GP_DEFAULTS', 'WarmStartGP', 'gp_forecast']

GP_DEFAULTS: dict[str, object] = {
    'window_s': None,
    'length_scale_bounds_s': (0.05, 100.0),
    'noise_level_bounds': (1e-6, 1.0),
    'normalize_y': True,
    'n_restarts_optimizer': 0,
}
"""Default keyword arguments of :func:`gp_forecast` (the settings of the comparison)."""

_INITIAL_LENGTH_SCALE_S = 1.0
"""Starting point of the RBF length-scale optimisation [s] (clipped into its bounds)."""

_INITIAL_NOISE_LEVEL = 1e-2
"""Starting point of the white-noise level optimisation (clipped into its bounds)."""

_CONSTANT_AXIS_RTOL = 1e-12
"""An axis whose peak-to-peak range is below this times (1 + max |p|) is treated as constant."""

_RANDOM_STATE = 0
"""Seed of the optimiser restarts, so that repeated calls give identical forecasts."""


def gp_forecast(
    history: NDArray[np.float64],
    steps: int,
    ts: float,
    *,
    window_s: float | None = None,
    length_scale_bounds_s: tuple[float, float] = (0.05, 100.0),
    noise_level_bounds: tuple[float, float] = (1e-6, 1.0),
    normalize_y: bool = True,
    n_restarts_optimizer: int = 0,
) -> NDArray[np.float64]:
    """
    Forecast future positions with one Gaussian-process regression per axis.

    Parameters
    ----------
    history : ndarray, shape (N, 3)
        Measured positions [m], one every ``ts`` seconds, oldest first, N >= 2.  The caller
        is expected to have validated it (finite values, correct shape).
    steps : int
        Number of future positions to predict (>= 1).
    ts : float
        Sample period of ``history`` and of the forecast [s] (> 0).
    window_s : float or None, optional
        Only the samples at most ``window_s`` seconds older than the newest one are used for
        the fit (at least the last two samples).  None uses the whole history.
    length_scale_bounds_s : tuple of float, optional
        Bounds of the RBF length scale [s].
    noise_level_bounds : tuple of float, optional
        Bounds of the white-noise level (in normalised units when ``normalize_y``).
    normalize_y : bool, optional
        Standardise each axis before the fit (sklearn ``normalize_y``).
    n_restarts_optimizer : int, optional
        Extra random restarts of the hyper-parameter optimisation.

    Returns
    -------
    ndarray, shape (steps, 3)
        Predictive mean of the positions [m] at +ts, ..., +steps * ts after the last sample.

    Raises
    ------
    ValueError
        If ``steps`` < 1, ``ts`` <= 0 or ``window_s`` <= 0.

    """
    if steps < 1:
        raise ValueError(f'steps must be >= 1, got {steps}')
    if not ts > 0.0:
        raise ValueError(f'ts must be > 0 s, got {ts}')
    if window_s is not None and not window_s > 0.0:
        raise ValueError(f'window_s must be > 0 s or None, got {window_s}')
    positions = np.asarray(history, dtype=np.float64)
    t_rel_s = ts * (np.arange(positions.shape[0]) - (positions.shape[0] - 1))
    if window_s is not None:
        n_keep = max(2, int(np.count_nonzero(t_rel_s >= -window_s - 1e-9 * ts)))
        positions = positions[-n_keep:]
        t_rel_s = t_rel_s[-n_keep:]
    t_fit = t_rel_s[:, np.newaxis]
    t_new = ts * np.arange(1, steps + 1, dtype=np.float64)[:, np.newaxis]

    forecast = np.empty((steps, 3))
    for axis in range(3):
        values = positions[:, axis]
        scale = 1.0 + float(np.max(np.abs(values)))
        if np.ptp(values) <= _CONSTANT_AXIS_RTOL * scale:
            forecast[:, axis] = values[-1]
            continue
        regressor = GaussianProcessRegressor(
            kernel=_kernel(length_scale_bounds_s, noise_level_bounds),
            normalize_y=normalize_y,
            n_restarts_optimizer=n_restarts_optimizer,
            random_state=_RANDOM_STATE,
        )
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', ConvergenceWarning)
            regressor.fit(t_fit, values)
        forecast[:, axis] = regressor.predict(t_new)
    return forecast


def _kernel(
    length_scale_bounds_s: tuple[float, float],
    noise_level_bounds: tuple[float, float],
) -> ConstantKernel:
    """Build the ``C * RBF + White`` kernel with starting points inside the given bounds."""
    length_scale_s = float(np.clip(_INITIAL_LENGTH_SCALE_S, *length_scale_bounds_s))
    noise_level = float(np.clip(_INITIAL_NOISE_LEVEL, *noise_level_bounds))
    return (
        ConstantKernel(1.0)
        * RBF(length_scale=length_scale_s, length_scale_bounds=length_scale_bounds_s)
        + WhiteKernel(noise_level=noise_level, noise_level_bounds=noise_level_bounds)
    )


class WarmStartGP:
    """
    The GP baseline as a user would build it for speed; one instance per obstacle.

    One multi-output fit of the three axes (shared kernel, each axis normalised),
    hyper-parameters optimised from the previous fit's values instead of a fixed start.

    Same kernel, bounds and window semantics as :func:`gp_forecast`.
    """

    def __init__(self, *, window_s: float | None = None,
                 length_scale_bounds_s: tuple[float, float] = (0.05, 100.0),
                 noise_level_bounds: tuple[float, float] = (1e-6, 1.0),
                 normalize_y: bool = True) -> None:
        self.window_s = window_s
        self._bounds = (length_scale_bounds_s, noise_level_bounds)
        self.normalize_y = normalize_y
        self.kernel = _kernel(length_scale_bounds_s, noise_level_bounds)

    def forecast(self, history: NDArray[np.float64], steps: int, ts: float
                 ) -> NDArray[np.float64]:
        """Return the (steps, 3) mean at +ts ... +steps ts; the fitted kernel starts the next."""
        positions = np.asarray(history, dtype=np.float64)
        t_rel_s = ts * (np.arange(positions.shape[0]) - (positions.shape[0] - 1))
        if self.window_s is not None:
            keep = max(2, int(np.count_nonzero(t_rel_s >= -self.window_s - 1e-9 * ts)))
            positions, t_rel_s = positions[-keep:], t_rel_s[-keep:]
        scale = 1.0 + np.max(np.abs(positions), axis=0)
        moving = np.ptp(positions, axis=0) > _CONSTANT_AXIS_RTOL * scale
        forecast = np.repeat(positions[-1:], steps, axis=0)
        if not moving.any():  # constant axes are held: they would only pull the shared kernel
            return forecast
        values = positions[:, moving]
        mean = values.mean(axis=0)
        # one scale for every axis (normalize_y would scale each axis to unit variance, and a
        # small sideways drift would then look like the noise of the forward motion)
        spread = float(np.sqrt(np.mean((values - mean) ** 2))) if self.normalize_y else 1.0
        regressor = GaussianProcessRegressor(kernel=self.kernel, normalize_y=False,
                                             random_state=_RANDOM_STATE)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', ConvergenceWarning)
            regressor.fit(t_rel_s[:, np.newaxis], (values - mean) / spread)
        self.kernel = regressor.kernel_
        t_new = ts * np.arange(1, steps + 1, dtype=np.float64)[:, np.newaxis]
        predicted = np.asarray(regressor.predict(t_new)).reshape(steps, -1)
        forecast[:, moving] = mean + spread * predicted
        return forecast
