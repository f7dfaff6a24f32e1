"""
Koopman-operator prediction of an obstacle's position: single-shot and incremental.

The pipeline of Bueno, Azarbahram, Farina and Fagiano (Sections III and V of the paper):

1. the buffer of raw positions is smoothed with a Savitzky-Golay filter;
2. the delay-embedded state theta(k) = [p(k); p(k - l_1); ...] is lifted by psi
   (:mod:`koopman_nav.prediction.observables`);
3. EDMD: K_tilde = O[:, 1:] pinv(O[:, :-1]) over snapshots of the lifted state, and the one-step
   operator K (:mod:`koopman_nav.prediction.edmd`);
4. the recursive rollout theta_mu = psi^-1(K psi(theta_{mu-1})), p_mu = theta_mu[0:3].

What is configurable, and the two presets, is in :mod:`koopman_nav.prediction.config`. On top
of the paper, the predictor can choose its own configuration online (lag spacing, smoothing
window, rank, or constant velocity instead): each candidate is fitted on the older part of the
buffer and scored on how well it predicts the newer part; the best is then fitted on the whole
buffer, falling through to the next-best when a fit is unusable
(:mod:`koopman_nav.prediction.selection`).

Whatever happens, predictions are finite and no step is faster than ``max_speed_m_s``: an
unusable fit falls back to constant velocity, then constant position, and says why.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

from koopman_nav.prediction._validation import as_history, as_position, check_steps
from koopman_nav.prediction.baselines import constant_velocity_forecast
from koopman_nav.prediction.config import KoopmanConfig
from koopman_nav.prediction.edmd import FitError, KoopmanModel
from koopman_nav.prediction.mixture import baseline_forecasts, noise_variance, OnlineMixture
from koopman_nav.prediction.selection import (fit_ranked, PREFERS_CV, roll_buffer, select_config,
                                              Selection)
from koopman_nav.prediction.streaming import _limit_steps, _SampleBuffer
import numpy as np
from numpy.typing import ArrayLike, NDArray

# Forecasts from fewer samples are all constant position: they tie and teach the mixture nothing.
_FEWEST_SCORED_SAMPLES = 2


@dataclass(frozen=True)
class Forecast:
    """
    Predicted positions and how they were made.

    Attributes
    ----------
    positions: (steps, 3) predicted positions [m] at k+1 ... k+steps.
    method: 'koopman', 'constant_velocity' or 'constant_position'.
    fallback_reason: why the Koopman prediction was not used, or None.
    config: the configuration that made a Koopman prediction (the selected one), or None.
    radius: (steps,) radius [m] per step within which the true position lies with probability
        ``config.coverage`` (conformal quantiles of the predictor's own recent residuals), or
        None where no residual was kept (the constant-velocity path of ``forecast``).
    weights: (steps, E) weights of the experts of the online mixture per step, or None.
    experts: names of the experts, the columns of ``weights``.

    ``method`` and ``fallback_reason`` describe the Koopman expert; ``positions`` is the
    mixture's combination of it with the baseline experts (the Koopman prediction alone when
    the configuration lists no baseline expert).

    """

    positions: NDArray[np.float64]
    method: str
    fallback_reason: str | None = None
    config: KoopmanConfig | None = None
    radius: NDArray[np.float64] | None = None
    weights: NDArray[np.float64] | None = None
    experts: tuple[str, ...] = ()


def _fallback(history: NDArray[np.float64], steps: int, config: KoopmanConfig, reason: str
              ) -> Forecast:
    """Constant velocity when two or more samples exist, else constant position."""
    positions = constant_velocity_forecast(history, steps, config.ts,
                                           window=config.fallback_window,
                                           max_speed_m_s=config.max_speed_m_s)
    method = 'constant_velocity' if history.shape[0] >= 2 else 'constant_position'
    return Forecast(positions=positions, method=method, fallback_reason=reason)


def koopman_forecast(history: ArrayLike, steps: int, config: KoopmanConfig | None = None
                     ) -> Forecast:
    """
    Fit on ``history`` (N, 3) sampled every ``config.ts`` and predict ``steps`` ahead.

    Raises ValueError for bad input; falls back (and says why) when the fit is unusable.
    """
    config = KoopmanConfig() if config is None else config
    return _koopman_forecast(as_history(history), check_steps(steps), config)


def _koopman_forecast(history: NDArray[np.float64], steps: int, config: KoopmanConfig
                      ) -> Forecast:
    if config.mixture_replay_samples > 0:
        return _replayed_forecast(history, steps, config)
    return _single_fit_forecast(history, steps, config)


def _replayed_forecast(history: NDArray[np.float64], steps: int, config: KoopmanConfig
                       ) -> Forecast:
    """
    Replay a :class:`KoopmanPredictor` over the history, then predict from the newest sample.

    It runs as the node would (refit every T_kappa, ending on a refit; a prediction every
    sample over the newest ``mixture_replay_samples``), so that the mixture's weights and
    the radius come from the predictor's own past forecasts.
    """
    count = history.shape[0]
    start = max(0, count - config.mixture_replay_samples)
    predictor = KoopmanPredictor(config)
    predictor._preload(history[:start])
    kappa = config.kappa_samples
    for index in range(start, count):
        predictor._append(index * config.ts, history[index])
        if index == count - 1:  # a single-shot call selects on the whole history
            predictor._selected_at_s = -math.inf
        if (count - 1 - index) % kappa == 0 or index == start:
            predictor.refit()
        if index < count - 1:
            predictor.predict(config.mixture_steps)
    return predictor.forecast(steps)


def _single_fit_forecast(history: NDArray[np.float64], steps: int, config: KoopmanConfig
                         ) -> Forecast:
    """One selection and fit on the whole history, no mixture and no radius."""
    config = config.for_history(history.shape[0])
    selection = select_config(history, config) if config.selects else None
    if selection is not None and selection.prefers_constant_velocity:
        return _fallback(history, steps, config, PREFERS_CV)
    ranked = selection.ranked if selection is not None else (config,)
    fit = fit_ranked(history, ranked, steps)
    if fit.predictions is None:
        return _fallback(history, steps, config, fit.reason or 'no candidate')
    return Forecast(positions=fit.predictions, method='koopman', config=fit.config)


@dataclass
class KoopmanPredictor:
    """
    Incremental Koopman predictor for one obstacle, as the MPC node uses it.

    ``update(t, position)`` appends a sample every Ts, ``refit()`` recomputes K (the node calls it
    every T_kappa = 1 s; the online selection, if configured, is repeated every
    ``selection_period_s``), ``predict(steps)`` rolls the latest K out from the newest samples.
    While the history is in its warm-up (shorter than the full embedding needs) and
    ``config.warmup_refit_every_sample`` is set, ``predict`` first refits on the samples that
    arrived since the last fit: the fit of a young track changes with every sample.

    Attributes
    ----------
    config: the predictor's parameters.
    model: the last usable fit, or None.
    selection: the last online selection, or None.
    fallback_reason: why the last refit or prediction fell back, or None.

    """

    config: KoopmanConfig = field(default_factory=KoopmanConfig)
    model: KoopmanModel | None = field(default=None, init=False)
    selection: Selection | None = field(default=None, init=False)
    fallback_reason: str | None = field(default='not fitted yet', init=False)
    _fit_config: KoopmanConfig | None = field(default=None, init=False, repr=False)
    _selected_at_s: float = field(default=-math.inf, init=False, repr=False)
    _selected_for: KoopmanConfig | None = field(default=None, init=False, repr=False)
    _fitted_at_s: float = field(default=-math.inf, init=False, repr=False)
    _samples: _SampleBuffer = field(init=False, repr=False)
    _mixture: OnlineMixture = field(init=False, repr=False)
    _experts: tuple[str, ...] = field(default=(), init=False, repr=False)
    _warmup_samples: int = field(default=0, init=False, repr=False)
    _noise_variance: float | None = field(default=None, init=False, repr=False)
    # The samples of the noise estimate when it was deferred (no radius used it yet), or None.
    _noise_rows: NDArray[np.float64] | None = field(default=None, init=False, repr=False)
    _resampled: NDArray[np.float64] | None = field(default=None, init=False, repr=False)
    # The earlier time of the newest pair of consecutive samples not Ts apart: the buffer is on
    # the grid (no resampling needed) while that sample is older than the oldest kept.
    _irregular_after_s: float = field(default=-math.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        config = self.config
        self._samples = _SampleBuffer(max(config.window_samples, config.fallback_window,
                                          *config.mixture_cv_windows,
                                          *config.mixture_position_windows))
        self._mixture = OnlineMixture(
            len(config.expert_names), config.mixture_steps, config.ts,
            forgetting=config.mixture_forgetting, sharpness=config.mixture_sharpness,
            floor_m=config.mixture_floor_m, coverage=config.coverage,
            window=config.conformal_window, min_residuals=config.conformal_min_residuals,
            prior_speed_m_s=config.radius_prior_speed_m_s,
            adaptation=config.conformal_adaptation, noise_factor=config.radius_noise_factor)
        self._experts = config.expert_names
        # Below this many samples a prediction refits first (0: never; see the class doc).
        self._warmup_samples = (config.min_samples if config.warmup_refit_every_sample
                                and config.warmup_lags else 0)

    @property
    def operator(self) -> NDArray[np.float64] | None:
        """Return the fitted one-step Koopman operator K, or None."""
        return None if self.model is None else self.model.operator

    @property
    def active_config(self) -> KoopmanConfig:
        """Return the configuration of the current fit (the selected candidate, if any)."""
        return self._fit_config or self.config

    @property
    def sample_count(self) -> int:
        """Return the number of samples in the buffer."""
        return len(self._samples)

    def reset(self) -> None:
        """Forget the history, the fit and the selection."""
        self._samples.clear()
        self._resampled = None
        self._irregular_after_s = -math.inf
        self.model = None
        self.selection = None
        self._fit_config = None
        self._selected_at_s = -math.inf
        self._selected_for = None
        self._fitted_at_s = -math.inf
        self.fallback_reason = 'not fitted yet'
        self._mixture.reset()
        self._noise_variance = self._noise_rows = None

    def update(self, t: float, position: ArrayLike) -> None:
        """
        Append the position (3,) [m] observed at time t [s]; t must increase.

        A gap longer than ``config.max_gap_s`` starts a new history (and drops the fit).
        """
        position = as_position(position)
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f't: expected a finite time, got {t}')
        if self._samples:
            last = self._samples.last_time
            if t <= last:
                raise ValueError(f't: expected a time after the last sample {last} s, got {t} s')
            if t - last > self.config.max_gap_s:
                self.reset()
                self.fallback_reason = 'history restarted after a gap'
        self._append(t, position)

    def _append(self, t: float, position: NDArray[np.float64]) -> None:
        """Append a validated sample and score the kept forecasts that it completes."""
        self._store(t, position)
        self._mixture.observe(t, position)

    def _store(self, t: float, position: NDArray[np.float64]) -> None:
        """Append a validated sample to the buffer."""
        if self._samples:
            last, ts = self._samples.last_time, self.config.ts
            if not abs((t - last) - ts) < 0.25 * ts:
                self._irregular_after_s = last
        self._samples.append(t, position)
        self._resampled = None

    def _preload(self, positions: NDArray[np.float64]) -> None:
        """Fill the buffer with samples every Ts from t = 0 (no forecast to score yet)."""
        for index in range(max(0, positions.shape[0] - self._samples._capacity),
                           positions.shape[0]):
            self._store(index * self.config.ts, positions[index])

    def history(self) -> NDArray[np.float64]:
        """
        Return the buffered positions resampled every Ts, ending at the newest sample; (L, 3).

        Missed samples (a scan without the obstacle) are filled by linear interpolation.
        """
        return self._history().copy()

    def _history(self) -> NDArray[np.float64]:
        """:meth:`history` without the copy (read-only), resampled once per new sample."""
        if self._resampled is None:
            self._resampled = self._resample()
            self._resampled.setflags(write=False)
        return self._resampled

    def _resample(self) -> NDArray[np.float64]:
        rows = self._samples.rows
        times, positions = rows[:, 0], rows[:, 1:]
        ts = self.config.ts
        if times.size < 2 or self._irregular_after_s < times[0]:  # every pair Ts apart
            return positions
        count = int(math.floor((times[-1] - times[0]) / ts + 1e-9)) + 1
        grid = times[-1] - ts * np.arange(count - 1, -1, -1)
        return np.column_stack([np.interp(grid, times, positions[:, axis]) for axis in range(3)])

    def refit(self) -> bool:
        """Refit K on the buffer; True if the fit is usable (else the old fit is dropped)."""
        self._noise_variance = self._noise_rows = None
        history = self._history()
        config = self.config.for_history(history.shape[0])
        if history.shape[0] > 0:
            self._fitted_at_s = self._samples.last_time
        if config.selects and history.shape[0] > 0 and (
                self._samples.last_time - self._selected_at_s >= config.selection_period_s
                or self.selection is None or self._selected_for is not config):
            self.selection = select_config(history, config)
            self._selected_at_s = self._samples.last_time
            self._selected_for = config
        elif not config.selects:  # e.g. out of a selecting warm-up into a fixed configuration
            self.selection = None
        if self.selection is not None and self.selection.prefers_constant_velocity:
            self.model, self._fit_config, self.fallback_reason = None, None, PREFERS_CV
            return False
        ranked = self.selection.ranked if self.selection is not None else (config,)
        fit = fit_ranked(history, ranked)
        self.model, self._fit_config, self.fallback_reason = fit.model, fit.config, fit.reason
        return fit.model is not None

    def predict(self, steps: int) -> NDArray[np.float64]:
        """
        Predicted positions (steps, 3) [m] at the next ``steps`` samples after the newest one.

        The online mixture's combination of the Koopman expert and the baselines (see
        :meth:`forecast`, which also gives the radius). The Koopman expert falls back to constant
        velocity (or constant position) without a usable fit, and when the rollout is not
        physical; ``fallback_reason`` says which. Raises ValueError with no sample at all.
        """
        return self.forecast(steps).positions

    def radius(self, steps: int) -> NDArray[np.float64]:
        """Return the (steps,) radius [m] per step of the current prediction at ``coverage``."""
        return self._radius(check_steps(steps))

    def _radius(self, steps: int) -> NDArray[np.float64]:
        if self._noise_variance is None:  # estimated once per refit: it changes slowly
            config = self.config
            if not self._mixture.uses_noise:  # the prior radius: the estimate can wait
                if self._noise_rows is None:  # of the samples it would have been made of now
                    self._noise_rows = self._samples.rows[-config.conformal_window:, 1:].copy()
                return self._mixture.radius(steps, 0.0)
            rows = (self._noise_rows if self._noise_rows is not None
                    else self._samples.rows[-config.conformal_window:, 1:])
            self._noise_variance = 0.0 if not config.noise_savgol_window else noise_variance(
                rows, config.noise_savgol_window, config.savgol_polyorder)
        return self._mixture.radius(steps, self._noise_variance)

    def forecast(self, steps: int) -> Forecast:
        """
        Return the prediction of :meth:`predict` with its radius and expert weights per step.

        Each call is kept (one per newest sample, the last call wins) and scored as the samples
        it predicted arrive; that is what the weights and the radius learn from.
        """
        steps = check_steps(steps)
        config = self.config
        span = max(steps, config.mixture_steps)
        koopman = self._koopman_predict(span)
        history = self._history()
        experts = koopman.positions[None]
        if len(self._experts) > 1:
            experts = np.concatenate([experts, baseline_forecasts(
                history, span, config.ts, cv_windows=config.mixture_cv_windows,
                position_windows=config.mixture_position_windows,
                damping_s=config.mixture_damping_s, damping_window=config.fallback_window,
                max_speed_m_s=config.max_speed_m_s)])
        combined = _limit_steps(self._mixture.combine(experts), config.max_speed_m_s * config.ts)
        radius = self._radius(span)
        if len(self._samples) >= _FEWEST_SCORED_SAMPLES:
            self._mixture.record(self._samples.last_time, experts, combined)
        weights = self._mixture.weights()
        if steps > weights.shape[0]:
            weights = np.vstack([weights, np.repeat(weights[-1:], steps - weights.shape[0], 0)])
        return Forecast(positions=combined[:steps], method=koopman.method,
                        fallback_reason=koopman.fallback_reason, config=koopman.config,
                        radius=radius[:steps], weights=weights[:steps],
                        experts=self._experts)

    def _koopman_predict(self, steps: int) -> Forecast:
        """Return the Koopman expert's prediction (or its fallback) from the newest samples."""
        if not self._samples:
            raise ValueError('predict: no sample yet; call update(t, position) first')
        if (len(self._samples) < self._warmup_samples
                and self._samples.last_time != self._fitted_at_s):
            self.refit()
        history = self._history()
        config = self.active_config
        if self.model is None:
            reason = self.fallback_reason or 'no usable fit'
            return _fallback(history, steps, config, reason)
        try:
            predictions = roll_buffer(self.model, history, steps, config)
        except FitError as error:
            self.fallback_reason = f'unusable rollout: {error}'
            return _fallback(history, steps, config, self.fallback_reason)
        self.fallback_reason = None
        return Forecast(positions=predictions, method='koopman', config=config)
