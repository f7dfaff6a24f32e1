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
                                         position_map, rollout, rollout_state, uses_position_map)
from koopman_nav.prediction.smoothing import smooth, smooth_tail, tail_operator
import numpy as np
from numpy.typing import NDArray

PREFERS_CV = 'validation: constant velocity predicts the newer samples better'

# Validation errors below this [m] are rounding, not information: such candidates tie.
_SCORE_RESOLUTION_M = 1e-6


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


def roll_window(model: KoopmanModel, history: NDArray[np.float64], steps: int,
                config: KoopmanConfig) -> NDArray[np.float64]:
    """
    Return :func:`roll` from the raw ``history`` (its smoothed tail), in one matrix product.

    Smoothing, the rollout state and the rollout are linear in the newest samples, so a fit
    composes them once per history length (docs/design/prediction.md, "Window map"); the
    first three outputs are the smoothed newest position the speed check starts from.
    """
    # The newest rows the smoothed tail reads, without the oldest rows' edge fit: the map then
    # serves every history length, up to the rounding of the smoothing coefficients.
    length = min(history.shape[0], config.window_samples,
                 max(model.lags) + 1 + max(config.savgol_window, 1))
    window = _window_map(model, length, steps, config) if uses_position_map(model) else None
    if window is None:
        return roll(model, smoothed_tail(history, config), steps, config)
    matrix, offset, first = window
    with np.errstate(over='ignore', invalid='ignore'):  # a wild fit overflows: caught below
        out = matrix @ history[history.shape[0] - length + first:].ravel() + offset
    if not np.isfinite(out).all():
        raise FitError('rollout is not finite')
    predictions = out[3:].reshape(steps, 3)
    check_speed(out[:3], predictions, config.ts, config.max_speed_m_s)
    return predictions


def _window_map(model: KoopmanModel, length: int, steps: int, config: KoopmanConfig
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], int] | None:
    """
    Return (G, g, first): [smoothed newest; positions] = G x[first:].ravel() + g, or None.

    None the first time a fit asks for it: a fit that predicts once (a warm-up fit, refitted
    at every sample) would not pay back the composition.
    """
    key = (length, steps, config.savgol_window, config.savgol_polyorder)
    maps = model._position_maps
    cached = maps.get(key)
    if cached is None:
        seen = ('seen',) + key
        if seen not in maps:
            maps[seen] = ()
            return None
        matrix, offset = position_map(model, steps)
        lags = model.lags
        operator = tail_operator(length, config.savgol_window, config.savgol_polyorder,
                                 max(lags) + 1)
        rows = (-1 - np.asarray(lags) if model.rollout_mode == 'lifted'
                else -1 - np.arange(max(lags) + 1))
        picked, newest = operator[rows], operator[-1]
        first = int(np.flatnonzero(picked.any(axis=0) | (newest != 0.0))[0])
        picked, newest = picked[:, first:], newest[first:]
        count = length - first
        fused = np.einsum('rkj,ki->rij', matrix.reshape(matrix.shape[0], rows.size, 3),
                          picked).reshape(-1, 3 * count)
        head = np.einsum('i,jk->jik', newest, np.eye(3)).reshape(3, 3 * count)
        origin = model.origin
        shift = offset - matrix @ np.tile(origin, rows.size) + np.tile(origin, steps)
        cached = maps[key] = (np.vstack([head, fused]), np.concatenate([np.zeros(3), shift]),
                              first)
    return cached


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
    reasons = []
    for candidate in ranked:
        if history.shape[0] < candidate.min_samples:
            reasons.append(f'insufficient history: {history.shape[0]} samples, a fit needs '
                           f'{candidate.min_samples}')
            continue
        try:
            smoothed = smoothed_window(history, candidate)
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
