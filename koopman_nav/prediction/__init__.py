"""
Obstacle-position prediction: the Koopman predictor of the paper and its baselines.

Pure numpy/scipy (scikit-learn for the GP baseline); no ROS. The entry points are

- :func:`forecast`, a single-shot prediction from a position history, for every method;
- :class:`KoopmanPredictor`, the incremental form the MPC node keeps per obstacle.
"""

from __future__ import annotations

from typing import Any

from koopman_nav.prediction._validation import as_history, check_steps
from koopman_nav.prediction.baselines import constant_velocity_forecast
from koopman_nav.prediction.config import KoopmanConfig
from koopman_nav.prediction.edmd import fit_koopman, FitError, KoopmanModel
from koopman_nav.prediction.koopman import (_koopman_forecast, Forecast, koopman_forecast,
                                            KoopmanPredictor)
from koopman_nav.prediction.observables import LIFTING_NAMES, make_lift
from koopman_nav.prediction.selection import select_config, Selection
from koopman_nav.validation import positive
import numpy as np
from numpy.typing import ArrayLike, NDArray

METHODS = ('koopman', 'gp', 'constant_velocity')

__all__ = ['METHODS', 'LIFTING_NAMES', 'FitError', 'Forecast', 'KoopmanConfig', 'KoopmanModel',
           'KoopmanPredictor', 'Selection', 'constant_velocity_forecast', 'fit_koopman',
           'forecast', 'koopman_forecast', 'make_lift', 'select_config']

_CV_OPTIONS = ('window', 'max_speed_m_s')


def forecast(history: ArrayLike, steps: int, *, ts: float = 0.2, method: str = 'koopman',
             **options: Any) -> NDArray[np.float64]:
    """
    Predict an obstacle's positions ``steps`` samples past the end of ``history``.

    Args:
    ----
    history: (N, 3) raw, noisy positions [m] sampled every ``ts`` seconds, oldest first.
    steps: number of future samples, >= 1.
    ts: sampling period [s], > 0.
    method: 'koopman' (the default preset's online mixture of the Koopman fit with baseline
        experts; options: :class:`KoopmanConfig` fields, e.g. ``preset='paper'``,
        ``lifting='pva'``, ``history_vectors=10``; :func:`koopman_forecast` also returns the
        per-step radius), 'gp' (options: see
        :func:`koopman_nav.prediction.gaussian_process.gp_forecast`; the window defaults to the
        default Koopman window) or 'constant_velocity' (options: ``window`` [samples],
        ``max_speed_m_s``).

    Returns
    -------
    (steps, 3) predicted positions [m] at k+1 ... k+steps, k the last sample.

    Raises
    ------
    ValueError: bad history, steps, ts, method or option. Too little history is not an error:
        the Koopman method then falls back to constant velocity or constant position.

    """
    history = as_history(history)
    steps = check_steps(steps)
    ts = positive(ts, 'ts')
    if method == 'koopman':
        return _koopman_forecast(history, steps, KoopmanConfig.from_options(ts=ts, **options)
                                 ).positions
    if method == 'constant_velocity':
        unknown = sorted(set(options) - set(_CV_OPTIONS))
        if unknown:
            raise ValueError(f'unknown constant_velocity option(s) {unknown}; expected some of '
                             f'{list(_CV_OPTIONS)}')
        return constant_velocity_forecast(history, steps, ts, **options)
    if method == 'gp':
        from koopman_nav.prediction.gaussian_process import gp_forecast  # sklearn is slow to load
        if 'window_s' not in options:
            options['window_s'] = KoopmanConfig(ts=ts).window_s
        return gp_forecast(history, steps, ts, **options)
    raise ValueError(f'method: expected one of {METHODS}, got {method!r}')
