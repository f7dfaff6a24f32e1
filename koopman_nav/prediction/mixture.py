"""
Online aggregation of simple experts around the Koopman prediction, and its calibrated radius.

Why: on real motion no single predictor wins everywhere. The Koopman fit is far better than
constant velocity on racing laps and periodic paths, but worse on hand-flown drones and walking
people, where constant velocity, constant position or a velocity damped with the horizon win
(measured: ``python -m koopman_nav.bench.prediction --real DIR``). So every forecast the
predictor issues is kept, and each expert's step-mu prediction is scored against the sample
that arrives mu steps later. Per horizon step, the experts are weighted by their exponentially
forgotten mean squared error: w_e = exp(-sharpness (mse_e / mse_best - 1)), normalised.

The same residuals, those of the combined forecast, give its uncertainty: the radius of step mu
is the split-conformal quantile (level ``coverage``) of the newest residual norms at step mu.
Steps without enough residuals yet scale the longest step that has them by mu / mu'; with none
at all the radius is ``radius_prior_speed_m_s`` times the lead time.

Pure numpy, no ROS; one :class:`OnlineMixture` per obstacle.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_coeffs

KOOPMAN_EXPERT = 'koopman'
_LAG_TOLERANCE = 0.25  # [samples] a sample this close to origin + mu Ts scores step mu
_NEVER = -1e18  # [s] origin time of an empty slot: never due
_CHI2_1_MEDIAN = 0.454936423119572  # median of a chi-squared variable with 1 degree of freedom
_TINY = 1e-300  # guards the division of steps not scored yet (their weights are not used)


def expert_names(cv_windows: tuple[int, ...], position_windows: tuple[int, ...],
                 damping_s: tuple[float, ...]) -> tuple[str, ...]:
    """Names of the experts in forecast order: the Koopman prediction first, then the baselines."""
    return ((KOOPMAN_EXPERT,) + tuple(f'constant_velocity_{w}' for w in cv_windows)
            + tuple(f'constant_position_{w}' for w in position_windows)
            + tuple(f'damped_velocity_{tau:g}s' for tau in damping_s))


@functools.lru_cache(maxsize=128)
def _line_fit_rows(count: int, windows: tuple[int, ...], ts: float) -> NDArray[np.float64]:
    """
    Return the (2 W, count) rows of the line fits, linear in the samples.

    For each window w, the position now and the velocity of the least-squares line through
    the newest min(w, count) of ``count`` samples.
    """
    rows = np.zeros((2 * len(windows), count))
    for index, window in enumerate(windows):
        used = min(window, count)
        if used < 2:
            rows[2 * index, count - 1] = 1.0
            continue
        times = (np.arange(used) - (used - 1)) * ts
        centred = times - times.mean()
        slope = centred / (centred @ centred)
        rows[2 * index + 1, count - used:] = slope
        rows[2 * index, count - used:] = 1.0 / used - slope * times.mean()
    rows.setflags(write=False)
    return rows


def baseline_forecasts(history: NDArray[np.float64], steps: int, ts: float, *,
                       cv_windows: tuple[int, ...], position_windows: tuple[int, ...],
                       damping_s: tuple[float, ...], damping_window: int,
                       max_speed_m_s: float) -> NDArray[np.float64]:
    """
    (E, steps, 3) forecasts of the baseline experts, in :func:`expert_names` order.

    constant velocity: a line fit of the newest w samples, extrapolated; constant position: the
    mean of the newest w samples; damped velocity: the line fit of ``damping_window`` samples with
    its velocity decaying with time constant tau, p + v tau (1 - exp(-t / tau)). Fitted speeds
    are capped at ``max_speed_m_s``. Every forecast is linear in the samples, so all of them are
    one cached matrix product.
    """
    longest = max(cv_windows + position_windows + (damping_window,))
    recent = history[-longest:]
    key = (recent.shape[0], steps, ts, cv_windows, position_windows, damping_s, damping_window)
    velocity_rows, forecast_matrix = _baseline_matrices(*key)
    velocities = velocity_rows @ recent
    if np.einsum('ij,ij->i', velocities, velocities).max(initial=0.0) > max_speed_m_s ** 2:
        return _capped_forecasts(recent, velocity_rows, velocities, key, max_speed_m_s)
    return (forecast_matrix @ recent).reshape(-1, steps, 3)


@functools.lru_cache(maxsize=128)
def _baseline_matrices(count: int, steps: int, ts: float, cv_windows: tuple[int, ...],
                       position_windows: tuple[int, ...], damping_s: tuple[float, ...],
                       damping_window: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the line fits' velocity rows and the (E steps, count) matrix of the forecasts."""
    fits = _line_fit_rows(count, cv_windows + (damping_window,), ts)
    positions, velocities = fits[0::2], fits[1::2]
    lead = _lead_factors(steps, ts, damping_s)
    blocks = [positions[i] + lead[0][:, None] * velocities[i] for i in range(len(cv_windows))]
    for window in position_windows:
        row = np.zeros(count)
        row[count - min(window, count):] = 1.0 / min(window, count)
        blocks.append(np.repeat(row[None], steps, axis=0))
    blocks += [positions[-1] + factor[:, None] * velocities[-1] for factor in lead[1:]]
    matrix = np.vstack(blocks) if blocks else np.zeros((0, count))
    velocities = np.ascontiguousarray(velocities)
    for array in (velocities, matrix):
        array.setflags(write=False)
    return velocities, matrix


def _capped_forecasts(recent: NDArray[np.float64], velocity_rows: NDArray[np.float64],
                      velocities: NDArray[np.float64], key: tuple, max_speed_m_s: float
                      ) -> NDArray[np.float64]:
    """Return :func:`baseline_forecasts` with fitted speeds above the cap scaled down."""
    count, steps, ts, cv_windows, position_windows, damping_s, damping_window = key
    fits = _line_fit_rows(count, cv_windows + (damping_window,), ts) @ recent
    positions = fits[0::2]
    speeds = np.linalg.norm(velocities, axis=1)
    velocities = velocities * np.minimum(1.0, max_speed_m_s / np.maximum(speeds, _TINY))[:, None]
    lead = _lead_factors(steps, ts, damping_s)
    cv = len(cv_windows)
    parts = [positions[:cv, None, :] + lead[0][None, :, None] * velocities[:cv, None, :]]
    if position_windows:
        means = np.stack([recent[-window:].mean(axis=0) for window in position_windows])
        parts.append(np.repeat(means[:, None, :], steps, axis=1))
    if damping_s:
        parts.append(positions[cv] + lead[1:, :, None] * velocities[cv])
    return np.concatenate(parts)


@functools.lru_cache(maxsize=16)
def _high_pass(window: int, polyorder: int) -> tuple[NDArray[np.float64], float]:
    """Return the kernel x - SG(x) at a window's centre, and its noise gain sum(k^2)."""
    kernel = -savgol_coeffs(window, polyorder)
    kernel[window // 2] += 1.0
    kernel.setflags(write=False)
    return kernel, float(kernel @ kernel)


@functools.lru_cache(maxsize=64)
def _high_pass_matrix(length: int, window: int, polyorder: int) -> NDArray[np.float64]:
    """(length - window + 1, length) banded matrix: row i applies the kernel to rows i.. i + w."""
    kernel, _ = _high_pass(window, polyorder)
    matrix = np.zeros((length - window + 1, length))
    for row in range(matrix.shape[0]):
        matrix[row, row:row + window] = kernel
    matrix.setflags(write=False)
    return matrix


def noise_variance(history: NDArray[np.float64], window: int, polyorder: int) -> float:
    """
    Robust per-axis variance [m^2] of the measurement noise in ``history`` (N, 3).

    The residual of a short Savitzky-Golay fit is mostly noise; its median square, divided by
    the filter's noise gain and by the median of chi-squared(1), estimates sigma^2 without being
    pulled up by the few samples where the motion changes fast. 0 when too short.
    """
    if window < polyorder + 2 or history.shape[0] < window:
        return 0.0
    _, gain = _high_pass(window, polyorder)
    residual = _high_pass_matrix(history.shape[0], window, polyorder) @ history
    return _median((residual * residual).ravel()) / (gain * _CHI2_1_MEDIAN)


def _median(values: NDArray[np.float64]) -> float:
    """Return ``np.median`` of a 1-D array by one partial sort (np.median's overhead is more)."""
    middle = values.size // 2
    if values.size % 2:
        return float(np.partition(values, middle)[middle])
    lower, upper = np.partition(values, (middle - 1, middle))[middle - 1:middle + 1]
    return float((lower + upper) / 2.0)


@functools.lru_cache(maxsize=64)
def _lead_factors(steps: int, ts: float, damping_s: tuple[float, ...]) -> NDArray[np.float64]:
    """(1 + D, steps): the lead times mu Ts, then tau (1 - exp(-mu Ts / tau)) per tau."""
    lead = ts * np.arange(1, steps + 1)
    factors = np.vstack([lead] + [tau * (1.0 - np.exp(-lead / tau)) for tau in damping_s])
    factors.setflags(write=False)
    return factors


class OnlineMixture:
    """
    Scores the experts' past forecasts as samples arrive; combines and bounds new ones.

    ``record(t, forecasts, combined)`` keeps what was predicted at origin t (the newest sample),
    ``observe(t, position)`` scores every kept forecast whose step lands on t, ``combine`` weights
    new expert forecasts, ``radius`` gives the per-step conformal radius of the combination.
    """

    def __init__(self, experts: int, steps: int, ts: float, *, forgetting: float,
                 sharpness: float, floor_m: float, coverage: float, window: int,
                 min_residuals: int, prior_speed_m_s: float, adaptation: float = 0.0,
                 noise_factor: float = 3.0) -> None:
        self.experts, self.steps, self.ts = experts, steps, ts
        self.forgetting, self.sharpness = forgetting, sharpness
        self.floor = floor_m ** 2
        self.coverage, self.window, self.min_residuals = coverage, window, min_residuals
        self.prior_speed_m_s = prior_speed_m_s
        self.adaptation, self.noise_factor = adaptation, noise_factor
        # The level changes after a miss and after a hit: adaptation (missed - (1 - coverage)).
        self._raise = adaptation * (1.0 - (1.0 - coverage))
        self._lower = adaptation * (0.0 - (1.0 - coverage))
        self._issued = np.full((steps, steps), np.inf)
        # What was predicted at the origin of each slot for each step: the experts, then their
        # combination. Row slot * steps + mu - 1 of the flat view is (slot, step mu), so the
        # forecasts a sample scores are one gather.
        self._kept = np.zeros((steps, steps, experts + 1, 3))
        self._kept_rows = self._kept.reshape(steps * steps, experts + 1, 3)
        self._issued_rows = self._issued.reshape(steps * steps)
        self._origins = np.full(steps, _NEVER)
        self._step_index = np.arange(steps)
        self._full_counts = np.full(steps, window)  # the residual counts once every window is full
        self._full_counts.setflags(write=False)
        # Whole numbers r with |r - middle| <= half are the steps 1 .. steps (one test, not two).
        self._middle_step, self._half_span = (steps + 1) / 2.0, (steps - 1) / 2.0
        self._lead = self._step_index + 1.0  # [samples] the lead of each step
        self._lead.setflags(write=False)
        self.reset()

    def reset(self) -> None:
        """Forget every forecast, score and residual."""
        self._origins[:] = _NEVER
        self._slot = 0
        # The forgotten squared errors per expert and step, and below them the forgotten count
        # of scores per step (the evidence): one array, so that a sample updates both at once.
        self._score = np.zeros((self.experts + 1, self.steps))
        self.loss, self.evidence = self._score[:-1], self._score[-1]
        self._residuals = np.full((self.steps, self.window), np.nan)
        # Residuals scored per step so far: the next one goes to column total % window, and
        # min(total, window) are kept. One counter for both, one update per sample.
        self._residual_total = np.zeros(self.steps, dtype=int)
        self._cached_weights: NDArray[np.float64] | None = None
        self._cached_radius: NDArray[np.float64] | None = None
        self._cached_noise = 0.0
        self._cached_measured = np.full(self.steps, np.inf)
        self.levels = np.full(self.steps, self.coverage)
        self._issued[:] = np.inf
        # Steady-state flags: each stays True once set (evidence and counts only grow until
        # the next reset), so the per-sample paths skip the checks they answer.
        self._all_scored = self._all_known = self._all_full = self._any_known = False
        self._finite_slots = 0  # slots whose kept radius is finite at every step (up to steps)

    def record(self, t: float, forecasts: NDArray[np.float64], combined: NDArray[np.float64]
               ) -> None:
        """
        Keep the expert forecasts and the combination made at origin t, and the radius now.

        The forecasts are (E, >= steps, 3); the radius valid now serves the adaptation of the
        quantile levels.
        """
        newest = self._origins[self._slot]
        if newest != t:  # a new origin: take the next slot
            self._slot = (self._slot + 1) % self.steps
            self._origins[self._slot] = t
        kept = self._kept[self._slot]
        kept[:, :-1] = forecasts[:, :self.steps].transpose(1, 0, 2)
        kept[:, -1] = combined[:self.steps]
        if self.adaptation:  # the radius issued now, in measurement space like the residuals
            if self._cached_radius is None:
                self.radius(self.steps, self._cached_noise)
            self._issued[self._slot] = self._cached_measured
            # Once every step is known the radius stays finite: count the slots kept since.
            if self._all_known and newest != t and self._finite_slots < self.steps:
                self._finite_slots += 1

    def observe(self, t: float, position: NDArray[np.float64]) -> None:
        """Score the kept forecasts whose step mu lands on the sample at t."""
        lags = (t - self._origins) / self.ts
        rounded = np.rint(lags)
        due = np.abs(lags - rounded) < _LAG_TOLERANCE
        due &= np.abs(rounded - self._middle_step) <= self._half_span  # 1 <= rounded <= steps
        slots = due.nonzero()[0]
        if slots.size == 0:
            return
        steps = rounded[slots].astype(int) - 1
        rows = slots * self.steps + steps
        errors = self._kept_rows[rows] - position  # (n, E + 1, 3)
        squared = np.einsum('nej,nej->ne', errors, errors)
        residual = np.sqrt(squared[:, -1])  # of the combination
        squared[:, -1] = 1.0  # the evidence row counts the scores
        score = self._score
        score[:, steps] = self.forgetting * score[:, steps] + squared.T
        total = self._residual_total[steps]
        self._residuals[steps, total % self.window] = residual
        self._residual_total[steps] = total + 1
        if not self._all_full:  # a young track (people: most of it) passes here
            fewest = int(self._residual_total.min())
            self._all_full = fewest >= self.window
            self._all_known = fewest >= self.min_residuals
            self._any_known = (self._any_known
                               or int(self._residual_total.max()) >= self.min_residuals)
        if not self._all_scored:
            self._all_scored = bool(self.evidence.all())
        if self.adaptation:  # adaptive conformal inference: a miss raises the level, a hit
            issued = self._issued_rows[rows]  # lowers it, so misses tend to 1 - coverage
            if self._finite_slots < self.steps:  # else every kept radius is finite
                tracked = np.isfinite(issued)
                if not tracked.all():
                    steps, issued, residual = steps[tracked], issued[tracked], residual[tracked]
            levels = self.levels[steps]
            levels += np.where(residual > issued, self._raise, self._lower)
            self.levels[steps] = np.minimum(np.maximum(levels, 0.0, out=levels), 1.0, out=levels)
        self._cached_weights = self._cached_radius = None

    def weights(self) -> NDArray[np.float64]:
        """
        Return the (steps, E) expert weights per horizon step, each row summing to 1.

        A step not scored yet takes the weights of the nearest shorter scored step (the nearest
        longer one before the first); with no score at all the Koopman expert (the first) has
        all the weight.
        """
        if self._cached_weights is not None:
            return self._cached_weights
        if self._all_scored:  # the steady state: every step has its own weights
            mse = self.loss / self.evidence + self.floor
            raw = np.exp(-self.sharpness * (mse / mse.min(axis=0) - 1.0))
            weights = (raw / raw.sum(axis=0)).T
        elif not self.evidence.any():
            weights = np.zeros((self.steps, self.experts))
            weights[:, 0] = 1.0
        else:
            scored = self.evidence > 0
            mse = self.loss / np.maximum(self.evidence, _TINY) + self.floor
            raw = np.exp(-self.sharpness * (mse / mse.min(axis=0) - 1.0))
            weights = (raw / raw.sum(axis=0)).T[_nearest_of(scored)]
        self._cached_weights = weights
        return weights

    def combine(self, forecasts: NDArray[np.float64]) -> NDArray[np.float64]:
        """
        Return the (S, 3) weighted combination of (E, S, 3) forecasts.

        Steps beyond ``steps`` reuse the last step's weights.
        """
        weights = self.weights()
        count = forecasts.shape[1]
        if count > self.steps:
            weights = np.vstack([weights, np.repeat(weights[-1:], count - self.steps, axis=0)])
        return np.einsum('se,esj->sj', weights[:count], forecasts)

    def radius(self, count: int, noise_variance_m2: float = 0.0) -> NDArray[np.float64]:
        """
        (count,) radius [m] per step: the conformal ``coverage`` quantile of the residuals.

        The residuals are taken against measured positions, so they include the measurement
        noise; with its per-axis variance sigma^2 given, ``noise_factor`` sigma^2 is taken out
        of each squared quantile, giving a radius about the true position (3 is the mean 3-D
        noise power; see :class:`~koopman_nav.prediction.KoopmanConfig`).
        """
        if self._cached_radius is None or self._cached_noise != noise_variance_m2:
            self._cached_radius = self._step_radius(noise_variance_m2)
            self._cached_noise = noise_variance_m2
        radius = self._cached_radius
        if count > self.steps:
            extra = np.arange(self.steps + 1, count + 1)
            radius = np.concatenate([radius, radius[-1] * extra / self.steps])
        return radius[:count].copy()

    @property
    def uses_noise(self) -> bool:
        """Tell whether :meth:`radius` reads the noise variance (a step has enough residuals)."""
        return self._any_known

    def _step_radius(self, noise_variance_m2: float) -> NDArray[np.float64]:
        lead = self._lead
        counts = (self._full_counts if self._all_full
                  else np.minimum(self._residual_total, self.window))
        if self._all_known:  # the steady state: every step is its own source
            ordered = np.sort(self._residuals, axis=1)
            ranks = np.minimum(counts, np.ceil((counts + 1) * self.levels).astype(int)) - 1
            measured = ordered[self._step_index, np.maximum(ranks, 0)]
            self._cached_measured = measured
            quantiles = np.sqrt(np.maximum(measured ** 2 - self.noise_factor * noise_variance_m2,
                                           0.0))
            return quantiles * lead / lead  # as the general path's quantiles[source] * lead /
            # (source + 1): the same rounding
        if not self._any_known:
            self._cached_measured = np.full(self.steps, np.inf)
            return np.asarray(self.prior_speed_m_s * self.ts * lead, dtype=np.float64)
        known = counts >= self.min_residuals
        ordered = np.sort(self._residuals, axis=1)  # nan (unfilled) sorts last
        ranks = np.minimum(counts, np.ceil((counts + 1) * self.levels).astype(int)) - 1
        measured = ordered[self._step_index, np.maximum(ranks, 0)]
        source = _nearest_of(known)
        self._cached_measured = np.where(known, measured, np.inf)
        quantiles = np.sqrt(np.maximum(measured ** 2 - self.noise_factor * noise_variance_m2, 0.0))
        return quantiles[source] * lead / (source + 1.0)


def _nearest_of(known: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Return :func:`_nearest` (read-only), computed once per mask: a young track repeats few."""
    return _nearest_cached(known.tobytes())


@functools.lru_cache(maxsize=256)
def _nearest_cached(mask: bytes) -> NDArray[np.intp]:
    source = _nearest(np.frombuffer(mask, dtype=np.bool_))
    source.setflags(write=False)
    return source


def _nearest(known: NDArray[np.bool_]) -> NDArray[np.intp]:
    """For each step, the nearest shorter step that is known (before the first: the first)."""
    index = np.arange(known.size)
    if known.all():  # the steady state: every step is its own source
        return index
    source = np.maximum.accumulate(np.where(known, index, -1))
    source[source < 0] = int(np.argmax(known))
    return source
