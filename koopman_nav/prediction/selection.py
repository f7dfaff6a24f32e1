"""
The online choice of the Koopman configuration, and the fits it ranks.

Each candidate of ``config.candidates()`` (lag spacing, smoothing window, rank, or constant
velocity instead) is fitted on the older part of the buffer and scored on how well it predicts
the newer part; the best is then fitted on the whole buffer, falling through to the next-best
when a fit is unusable (:func:`fit_ranked`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import functools
import math

from koopman_nav.prediction.baselines import constant_velocity_forecast
from koopman_nav.prediction.config import KoopmanConfig
from koopman_nav.prediction.edmd import (check_speed, fit_koopman, FitError, KoopmanModel,
                                         lag_rows, position_map, rollout, rollout_state,
                                         uses_position_map)
from koopman_nav.prediction.smoothing import smooth, smooth_tail
from koopman_nav.prediction.snapshots import shared_snapshots
import numpy as np
from numpy.typing import NDArray

PREFERS_CV = 'validation: constant velocity predicts the newer samples better'

# Validation errors below this [m] are rounding, not information: such candidates tie.
_SCORE_RESOLUTION_M = 1e-6
# A squared step below this share of the squared speed limit passes the speed check whatever
# the rounding; closer to the limit, check_speed decides exactly.
_CLEAR_OF_LIMIT = 1.0 - 1e-6


@dataclass(frozen=True)
class Selection:
    """
    The outcome of the online choice of configuration.

    Attributes
    ----------
    ranked: the candidates, best first; the fit takes the first one that is usable on the whole
        buffer.
    scores: validation RMSE [m] of every candidate (inf: unusable), in candidate order.
    constant_velocity_score: validation RMSE [m] of constant velocity, or None if not validated.
    margin: relative improvement constant velocity needs over the best candidate to be used.

    """

    ranked: tuple[KoopmanConfig, ...]
    scores: tuple[float, ...]
    constant_velocity_score: float | None = None
    margin: float = 0.0

    @property
    def prefers_constant_velocity(self) -> bool:
        """
        Tell whether constant velocity validated clearly better than every usable candidate.

        With no usable candidate the Koopman fits are tried anyway, so their reasons are told.
        """
        best = min(self.scores)
        if self.constant_velocity_score is None or not math.isfinite(best):
            return False
        return (max(self.constant_velocity_score, _SCORE_RESOLUTION_M)
                < max(best, _SCORE_RESOLUTION_M) * (1.0 - self.margin))

    @property
    def config(self) -> KoopmanConfig:
        """Return the best-ranked candidate."""
        return self.ranked[0]


def smoothed_window(history: NDArray[np.float64], config: KoopmanConfig) -> NDArray[np.float64]:
    return smooth(history[-config.window_samples:], config.savgol_window,
                  config.savgol_polyorder)


def smoothed_tail(history: NDArray[np.float64], config: KoopmanConfig) -> NDArray[np.float64]:
    """Return the newest max(delay_lags) + 1 rows of :func:`smoothed_window`: a rollout's start."""
    return smooth_tail(history[-config.window_samples:], config.savgol_window,
                       config.savgol_polyorder, max(config.delay_lags) + 1)


def roll(model: KoopmanModel, smoothed: NDArray[np.float64], steps: int,
         config: KoopmanConfig) -> NDArray[np.float64]:
    """Return the model's prediction from the newest smoothed samples; FitError if unphysical."""
    predictions = rollout(model, rollout_state(smoothed, model, config), steps)
    check_speed(smoothed[-1], predictions, config.ts, config.max_speed_m_s)
    return predictions


def roll_buffer(model: KoopmanModel, history: NDArray[np.float64], steps: int,
                config: KoopmanConfig) -> NDArray[np.float64]:
    """
    Return :func:`roll` from the raw ``history`` (its smoothed tail), with fewer array calls.

    The same operations as ``roll(model, smoothed_tail(history, config), steps, config)``, so
    the same numbers; the streaming predictor calls it every period. The speed check runs in
    full only when a step comes near the limit (or is not finite).
    """
    if not uses_position_map(model):
        return roll(model, smoothed_tail(history, config), steps, config)
    smoothed = smoothed_tail(history, config)
    if model.rollout_mode == 'lifted':
        state = (smoothed[lag_rows(model.lags)] - model.origin).reshape(-1)
    else:
        state = rollout_state(smoothed, model, config)
    with np.errstate(over='ignore', invalid='ignore'):  # a wild fit overflows: caught below
        matrix, offset = position_map(model, steps)
        predictions = (matrix @ state + offset).reshape(steps, 3) + model.origin
        moves = np.empty_like(predictions)
        np.subtract(predictions[0], smoothed[-1], out=moves[0])
        np.subtract(predictions[1:], predictions[:-1], out=moves[1:])
        longest = np.einsum('ij,ij->i', moves, moves).max()
    # Well inside the speed limit (and finite: NaN fails the test) needs no further check;
    # otherwise the exact checks decide and say why.
    if not longest < _CLEAR_OF_LIMIT * (config.max_speed_m_s * config.ts) ** 2:
        if not np.isfinite(predictions).all():
            raise FitError('rollout is not finite')
        check_speed(smoothed[-1], predictions, config.ts, config.max_speed_m_s)
    return predictions


def _fit_and_roll(history: NDArray[np.float64], steps: int, config: KoopmanConfig
                  ) -> NDArray[np.float64]:
    """Koopman prediction from a validated history, or FitError / LinAlgError."""
    smoothed = smoothed_window(history, config)
    return roll(fit_koopman(smoothed, config), smoothed, steps, config)


@dataclass(frozen=True)
class RankedFit:
    """The first usable candidate's fit (and prediction), or why none was usable."""

    model: KoopmanModel | None
    config: KoopmanConfig | None
    predictions: NDArray[np.float64] | None
    reason: str | None


def fit_ranked(history: NDArray[np.float64], ranked: tuple[KoopmanConfig, ...],
               steps: int | None = None) -> RankedFit:
    """Fit the candidates in rank order until one is usable (with ``steps``, its rollout too)."""
    if len(ranked) > 1:
        # Candidates with the same smoothing share the smoothed window, and with it (for equal
        # snapshot layouts) the lifted snapshots: the warm-up's ranks 3 and 5 differ in nothing
        # else.
        with shared_snapshots():
            return _fit_first_usable(history, ranked, steps, {})
    return _fit_first_usable(history, ranked, steps, None)


def _fit_first_usable(history: NDArray[np.float64], ranked: tuple[KoopmanConfig, ...],
                      steps: int | None,
                      smoothed_windows: dict[tuple, NDArray[np.float64]] | None) -> RankedFit:
    """:func:`fit_ranked`; ``smoothed_windows``: the smoothed windows so far, to share them."""
    reasons = []
    for candidate in ranked:
        if history.shape[0] < candidate.min_samples:
            reasons.append(f'insufficient history: {history.shape[0]} samples, a fit needs '
                           f'{candidate.min_samples}')
            continue
        try:
            if smoothed_windows is None:
                smoothed = smoothed_window(history, candidate)
            else:
                key = (candidate.window_samples, candidate.savgol_window,
                       candidate.savgol_polyorder)
                cached = smoothed_windows.get(key)
                if cached is None:
                    cached = smoothed_windows[key] = smoothed_window(history, candidate)
                smoothed = cached
            model = fit_koopman(smoothed, candidate)
            predictions = None if steps is None else roll(model, smoothed, steps, candidate)
        except (FitError, np.linalg.LinAlgError) as error:
            reasons.append(f'unusable fit: {error}')
            continue
        return RankedFit(model, candidate, predictions, None)
    if len(reasons) > 1:  # the best-ranked candidate's reason, and how many others failed
        reasons[0] += f' (and {len(reasons) - 1} other candidate(s) unusable)'
    return RankedFit(None, None, None, reasons[0] if reasons else 'no candidate')


def select_config(history: NDArray[np.float64], config: KoopmanConfig) -> Selection:
    """
    Choose among ``config.candidates()`` by validation on the buffer itself.

    For each of ``validation_origins`` origins (the newest ``validation_steps`` back from the
    end, then further back by the same amount) a candidate is fitted on the history before the
    origin and scored by the RMSE of its prediction of the raw samples after it (the noise adds
    the same to every candidate, so it does not change the ranking). An origin with fewer than
    ``config.validation_min_samples`` samples before it is not scored. Ties and all-unusable
    cases keep the first candidate.
    """
    candidates = config.candidates()
    if not config.selects:
        return Selection(ranked=candidates, scores=(0.0,))
    scores = [_validation_rmse(history, config, functools.partial(_fit_and_roll, config=candidate),
                               max(candidate.min_samples, config.validation_min_samples))
              for candidate in candidates]
    cv_score = None
    if config.select_constant_velocity:
        def cv_forecast(past, steps):
            return constant_velocity_forecast(past, steps, config.ts,
                                              window=config.fallback_window,
                                              max_speed_m_s=config.max_speed_m_s)

        cv_score = _validation_rmse(history, config, cv_forecast,
                                    max(min(candidate.min_samples for candidate in candidates),
                                        config.validation_min_samples))
    # The first candidate (the configured lags and window) ranks first unless another predicts
    # the newer samples clearly better: where all are at the noise floor the choice would be
    # noise. The others follow by score, and unusable ones come last.
    adjusted = [max(score, _SCORE_RESOLUTION_M) for score in scores]
    adjusted[0] *= 1.0 - config.selection_margin
    order = sorted(range(len(candidates)), key=lambda index: (adjusted[index], index))
    return Selection(ranked=tuple(candidates[index] for index in order), scores=tuple(scores),
                     constant_velocity_score=cv_score, margin=config.selection_margin)


def _validation_rmse(history: NDArray[np.float64], config: KoopmanConfig,
                     predict: Callable[[NDArray[np.float64], int], NDArray[np.float64]],
                     min_samples: int) -> float:
    """RMSE [m] of ``predict(past, steps)`` against the raw samples after each origin."""
    horizon = config.validation_steps
    squared, count = 0.0, 0
    for origin in range(config.validation_origins):
        end = history.shape[0] - horizon * (origin + 1)
        if end < min_samples:
            break
        try:
            predicted = predict(history[:end], horizon)
        except (FitError, np.linalg.LinAlgError):
            return math.inf
        squared += float(np.sum((predicted - history[end:end + horizon]) ** 2))
        count += horizon
    return math.sqrt(squared / count) if count else math.inf
