"""
The constant-velocity baseline, also the Koopman predictor's fallback.

(The Gaussian-process baseline of Olcay et al. 2024 lives in
:mod:`koopman_nav.prediction.gaussian_process`, since it needs scikit-learn.)
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray


@functools.lru_cache(maxsize=64)
def _mean_and_slope_rows(count: int, ts: float) -> tuple[NDArray[np.float64], float]:
    """
    Return the (2, count) rows of the mean and the velocity of a line fit, and the mean time.

    For ``count`` samples ``ts`` apart, the newest at time 0: the least-squares line through
    them is linear in the samples, so the fit is one cached matrix product.
    """
    times = (np.arange(count) - (count - 1)) * ts
    centred = times - times.mean()
    rows = np.vstack([np.full(count, 1.0 / count), centred / (centred @ centred)])
    rows.setflags(write=False)
    return rows, float(times.mean())


def constant_velocity_forecast(history: NDArray[np.float64], steps: int, ts: float, *,
                               window: int = 6, max_speed_m_s: float = math.inf
                               ) -> NDArray[np.float64]:
    """
    Extrapolate a least-squares line fit of the newest ``window`` samples of ``history``.

    Args:
    ----
    history: (N, 3) positions [m] every ``ts`` seconds, oldest first, N >= 1 (validated).
    steps: samples to predict.
    window: samples of the line fit; with a single sample this is constant position.
    max_speed_m_s: cap on the fitted speed [m/s].

    Returns
    -------
    (steps, 3) positions [m] at k+1 ... k+steps, from the fitted position at k.

    """
    if isinstance(window, bool) or not isinstance(window, int) or window < 2:
        raise ValueError(f'window: expected an integer >= 2, got {window!r}')
    recent = history[-window:]
    count = recent.shape[0]
    if count < 2:
        return np.repeat(recent[-1:], steps, axis=0)
    rows, mean_time = _mean_and_slope_rows(count, ts)
    mean_position, velocity = rows @ recent
    speed = math.sqrt(float(velocity @ velocity))
    if speed > max_speed_m_s:
        velocity *= max_speed_m_s / speed
    position_now = mean_position - velocity * mean_time
    return position_now + _lead_times(steps, ts) * velocity


@functools.lru_cache(maxsize=64)
def _lead_times(steps: int, ts: float) -> NDArray[np.float64]:
    """Return the (steps, 1) lead times ts * (1 .. steps) [s] (read-only)."""
    lead = np.asarray(ts * np.arange(1, steps + 1)[:, None], dtype=np.float64)
    lead.setflags(write=False)
    return lead
