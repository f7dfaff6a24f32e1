"""Koopman-operator prediction of an obstacle's position by EDMD on a delay embedding.

The pipeline of Bueno, Azarbahram, Farina and Fagiano (Sections III and V of the paper):

1. the buffer of raw positions is smoothed with a Savitzky-Golay filter;
2. the delay-embedded state theta(k) = [p(k); p(k - l_1); p(k - l_2)] (lags 0, 3, 6 samples,
   T_theta = 3 Ts) is lifted by psi (see :mod:`koopman_nav.prediction.observables`);
3. EDMD: K_tilde = O[:, 1:] pinv(O[:, :-1]) over snapshots of the lifted state, and, when the
   snapshots are T_kappa = 1 s apart, the one-step operator K = K_tilde^(Ts / T_kappa);
4. the recursive rollout theta_mu = psi^-1(K psi(theta_{mu-1})), p_mu = theta_mu[0:3].

``KoopmanConfig(preset='paper')`` is that pipeline as written (O = 10 snapshots 1 s apart, a
fractional matrix power). The default preset keeps the method but fixes what makes it fragile
(measured in the prediction benchmark, see the README): every consecutive pair of the window is a
snapshot, so K is fitted directly at Ts with no fractional power; the pseudo-inverse is truncated
to a low rank (projected DMD), which stops the fit from matching the noise; a constant observable
carries offsets; the window is 25 s; and the rollout keeps the delay embedding consistent by
shifting the known and predicted positions instead of predicting the delayed blocks too.

Conventions: data is row-wise (samples in rows), operators are column-wise (z' = K z). All
coordinates are taken relative to the latest smoothed position, so predictions are translation
invariant. Both the single-shot :func:`koopman_forecast` and the incremental
:class:`KoopmanPredictor` return finite positions whose step-to-step speed never exceeds
``max_speed_m_s``; an unusable fit falls back to constant velocity, then constant position, and
says why.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields
import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
import scipy.linalg

from koopman_nav.prediction._validation import (
    as_history, as_position, check_positive, check_steps)
from koopman_nav.prediction.observables import LIFTING_NAMES, LinearLift, make_lift
from koopman_nav.prediction.smoothing import smooth

PRESETS = ('default', 'paper')
# Rollout states up to this size are rolled out by doubling (see rollout()); above it, matrix
# squaring costs more than stepping.
_DOUBLING_MAX_STATE = 40
SNAPSHOT_MODES = ('all', 'kappa', 'strided')
ROLLOUT_MODES = ('shift', 'lifted')

# Fields a preset sets; anything given explicitly beside the preset overrides it.
_PRESET_VALUES: dict[str, dict[str, object]] = {
    'paper': dict(history_vectors=10, delay_lags=(0, 3, 6), lifting='pva',
                  constant_observable=False, snapshots='kappa', rank=0, rollout='lifted',
                  savgol_window=11, savgol_polyorder=3),
    'default': dict(history_vectors=25, delay_lags=(0, 3, 6), lifting='p',
                    constant_observable=True, snapshots='all', rank=5, rollout='shift',
                    savgol_window=11, savgol_polyorder=3),
}


@dataclass(frozen=True)
class KoopmanConfig:
    """Parameters of the Koopman predictor; ``preset`` fills the fields not given explicitly.

    Attributes
    ----------
    preset: 'default' (measured best, see the README) or 'paper' (the paper's literal pipeline).
    ts: sampling period of the position history [s] (the paper: Ts = 0.2 s).
    koopman_period_s: spacing T_kappa of the paper's snapshots [s] (the paper: 1 s).
    history_vectors: O, the number of T_kappa-spaced vectors that span the window (5..25). The
        window holds (O - 1) T_kappa / Ts + max(delay_lags) + 1 samples in every snapshot mode.
    delay_lags: lags [samples] of the delay embedding, starting at 0 (the paper: 0, 3, 6).
    lifting: 'p', 'pv' or 'pva' (see :mod:`koopman_nav.prediction.observables`).
    constant_observable: append the observable 1 to psi.
    snapshots: 'kappa' (O snapshots T_kappa apart, K = K_tilde^(Ts/T_kappa), the paper), 'all'
        (every consecutive pair at Ts, K fitted directly), or 'strided' (every pair T_kappa
        apart, then the fractional power).
    rank: truncation rank of the pseudo-inverse (projected DMD); 0 keeps every singular value
        above ``rcond``.
    rcond: relative cut-off of small singular values in the pseudo-inverse. The fit works on
        the Gram matrix, which resolves singular values down to about 1e-8 of the largest, so
        smaller ones are rounding noise, not data.
    rollout: 'shift' (predict the newest position, shift the delayed ones) or 'lifted' (the
        paper: theta_mu = psi^-1(K psi(theta_{mu-1})) for the whole state).
    savgol_window: Savitzky-Golay window [samples], odd; 0 or 1 turns smoothing off.
    savgol_polyorder: Savitzky-Golay polynomial order.
    max_speed_m_s: top speed of an obstacle [m/s]; a rollout faster than this is unusable.
    fallback_window: samples of the least-squares line fit of the constant-velocity fallback.
    max_gap_s: a gap in the history longer than this [s] starts a new history.
    """

    preset: str = 'default'
    ts: float = 0.2
    koopman_period_s: float = 1.0
    history_vectors: int | None = None
    delay_lags: tuple[int, ...] | None = None
    lifting: str | None = None
    constant_observable: bool | None = None
    snapshots: str | None = None
    rank: int | None = None
    rcond: float = 1e-6
    rollout: str | None = None
    savgol_window: int | None = None
    savgol_polyorder: int | None = None
    max_speed_m_s: float = 15.0
    fallback_window: int = 6
    max_gap_s: float = 1.0

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f'preset: expected one of {PRESETS}, got {self.preset!r}')
        for name, value in _PRESET_VALUES[self.preset].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        object.__setattr__(self, 'delay_lags', tuple(int(lag) for lag in self.delay_lags))
        check_positive(self.ts, 'ts')
        check_positive(self.koopman_period_s, 'koopman_period_s')
        check_positive(self.max_speed_m_s, 'max_speed_m_s')
        check_positive(self.max_gap_s, 'max_gap_s')
        check_positive(self.rcond, 'rcond')
        ratio = self.koopman_period_s / self.ts
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f'koopman_period_s: expected a whole multiple of ts = {self.ts} s, '
                             f'got {self.koopman_period_s} s')
        if not 2 <= int(self.history_vectors) <= 100:
            raise ValueError(f'history_vectors: expected an integer in 2..100 (the paper: 5..25), '
                             f'got {self.history_vectors}')
        if self.lifting not in LIFTING_NAMES:
            raise ValueError(f'lifting: expected one of {LIFTING_NAMES}, got {self.lifting!r}')
        if self.snapshots not in SNAPSHOT_MODES:
            raise ValueError(f'snapshots: expected one of {SNAPSHOT_MODES}, '
                             f'got {self.snapshots!r}')
        if self.rollout not in ROLLOUT_MODES:
            raise ValueError(f'rollout: expected one of {ROLLOUT_MODES}, got {self.rollout!r}')
        if int(self.rank) < 0:
            raise ValueError(f'rank: expected an integer >= 0 (0 = no truncation), '
                             f'got {self.rank}')
        if int(self.savgol_window) < 0 or int(self.savgol_polyorder) < 0:
            raise ValueError('savgol_window and savgol_polyorder: expected integers >= 0, got '
                             f'{self.savgol_window} and {self.savgol_polyorder}')
        if int(self.fallback_window) < 2:
            raise ValueError(f'fallback_window: expected an integer >= 2, '
                             f'got {self.fallback_window}')
        cached_lift(self.lifting, self.delay_lags, self.ts, bool(self.constant_observable))

    @classmethod
    def from_options(cls, **options: object) -> 'KoopmanConfig':
        """Build a config from keyword options (``preset`` plus any field), naming unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f'unknown Koopman option(s) {unknown}; expected some of '
                             f'{sorted(known)}')
        if isinstance(options.get('delay_lags'), list):
            options['delay_lags'] = tuple(options['delay_lags'])
        try:
            return _cached_config(tuple(sorted(options.items())))
        except TypeError:  # an unhashable option value: validate it uncached
            return cls(**options)

    @property
    def kappa_samples(self) -> int:
        """T_kappa / Ts, the snapshot spacing of the paper in samples."""
        return int(round(self.koopman_period_s / self.ts))

    @property
    def window_samples(self) -> int:
        """Samples of history the predictor uses (the newest ones)."""
        return self.kappa_samples * (int(self.history_vectors) - 1) + max(self.delay_lags) + 1

    @property
    def window_s(self) -> float:
        """Time span [s] of the history the predictor uses."""
        return (self.window_samples - 1) * self.ts

    @property
    def min_samples(self) -> int:
        """Fewest samples with which a Koopman fit is attempted (else the fallback is used)."""
        if self.snapshots == 'kappa':
            return self.window_samples
        pairs = 2 * (len(self.delay_lags) * 3 + int(self.constant_observable))
        return max(self.delay_lags) + self.kappa_samples + pairs


@dataclass(frozen=True)
class KoopmanModel:
    """A fitted Koopman predictor, in coordinates relative to ``origin``.

    Attributes
    ----------
    operator: (n_psi, n_psi) one-step Koopman operator K at Ts.
    operator_kappa: (n_psi, n_psi) K_tilde at the snapshot spacing (equal to operator for 'all').
    rollout_matrix: (n_s, n_s) F of the affine rollout s' = F s + g on the rollout state.
    rollout_offset: (n_s,) g.
    origin: (3,) position [m] subtracted from every position before the fit.
    singular_values: (n,) singular values of the snapshot matrix (all of them, before truncation).
    """

    operator: NDArray[np.float64]
    operator_kappa: NDArray[np.float64]
    rollout_matrix: NDArray[np.float64]
    rollout_offset: NDArray[np.float64]
    origin: NDArray[np.float64]
    singular_values: NDArray[np.float64]

    @property
    def spectral_radius(self) -> float:
        """Largest |eigenvalue| of the rollout matrix (> 1: the rollout grows)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.rollout_matrix))))


@dataclass(frozen=True)
class Forecast:
    """Predicted positions and how they were made.

    Attributes
    ----------
    positions: (steps, 3) predicted positions [m] at k+1 ... k+steps.
    method: 'koopman', 'constant_velocity' or 'constant_position'.
    fallback_reason: why the Koopman prediction was not used, or None.
    """

    positions: NDArray[np.float64]
    method: str
    fallback_reason: str | None = None


@functools.lru_cache(maxsize=128)
def _cached_config(items: tuple[tuple[str, object], ...]) -> KoopmanConfig:
    """Configs are frozen, so the validation of a repeated option set is done once."""
    return KoopmanConfig(**dict(items))


class FitError(RuntimeError):
    """A Koopman fit or rollout that is unusable; the message says why."""


@functools.lru_cache(maxsize=64)
def cached_lift(name: str, lags: tuple[int, ...], ts: float, constant: bool) -> LinearLift:
    """:func:`make_lift`, built once per configuration (its matrices are read-only)."""
    return make_lift(name, lags, ts, constant)


def delay_states(positions: NDArray[np.float64], lags: tuple[int, ...]) -> NDArray[np.float64]:
    """Row-wise delay states theta(j) = [p(j - l_0), p(j - l_1), ...] for j = max(lags) .. L-1.

    Args
    ----
    positions: (L, 3) positions, oldest first.
    lags: sample lags, starting at 0.

    Returns
    -------
    (L - max(lags), 3 len(lags)) array.
    """
    index = _delay_index(positions.shape[0], tuple(lags))
    return positions[index].reshape(index.shape[0], -1)


def _truncated_regression(x: NDArray[np.float64], y: NDArray[np.float64], rank: int,
                          rcond: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares K^T = pinv_r(x) y with the pseudo-inverse truncated to ``rank``.

    Works on the Gram matrix x^T x (d x d, d the lift dimension) rather than on x (n x d): its
    eigenvectors are x's right singular vectors and its eigenvalues their squares, and the
    symmetric eigensolver on it is 2-3 times faster than an SVD of x, the dominant cost of the fit.
    Singular values below ``rcond`` times the largest are dropped.

    Returns
    -------
    (d, d) K^T and the singular values of x, largest first.
    """
    gram = x.T @ x
    eigenvalues, eigenvectors = np.linalg.eigh(gram)
    eigenvalues, eigenvectors = eigenvalues[::-1], eigenvectors[:, ::-1]
    singular_values = np.sqrt(np.clip(eigenvalues, 0.0, None))
    if not singular_values.size or not singular_values[0] > 0.0:
        raise FitError('snapshot matrix is zero')
    keep = int(np.count_nonzero(singular_values > rcond * singular_values[0]))
    if rank > 0:
        keep = min(keep, rank)
    basis = eigenvectors[:, :keep]
    operator_t = (basis / eigenvalues[:keep]) @ (basis.T @ (x.T @ y))
    return operator_t, singular_values


def fractional_power(matrix: NDArray[np.float64], exponent: float) -> NDArray[np.float64]:
    """Real part of matrix^exponent, by eigendecomposition (Schur-Pade when that is ill-posed).

    The eigendecomposition costs about 0.05 ms on a 9 x 9 matrix, against 2.3 ms for
    ``scipy.linalg.fractional_matrix_power``; the two agree to 1e-10 when the eigenvectors are
    well conditioned, and the Schur-Pade algorithm takes over when they are not.
    """
    eigenvalues, eigenvectors = np.linalg.eig(matrix)
    if np.linalg.cond(eigenvectors) < 1e8:
        powered = (eigenvectors * eigenvalues.astype(complex) ** exponent) @ np.linalg.inv(
            eigenvectors)
    else:
        powered = scipy.linalg.fractional_matrix_power(matrix, exponent)
    result = np.real(powered)
    if not np.all(np.isfinite(result)):
        raise FitError('fractional matrix power is not finite')
    return result


@functools.lru_cache(maxsize=64)
def _delay_index(length: int, lags: tuple[int, ...]) -> NDArray[np.intp]:
    """Row indices (length - max(lags), len(lags)) that gather delay states from a window."""
    top = max(lags)
    index = np.arange(top, length)[:, None] - np.asarray(lags)[None, :]
    index.setflags(write=False)
    return index


def fit_koopman(smoothed: NDArray[np.float64], config: KoopmanConfig) -> KoopmanModel:
    """Fit the Koopman operator on a smoothed window (L, 3), newest last; raise FitError if unusable.

    ``smoothed`` must hold at least ``config.min_samples`` rows; only the newest
    ``config.window_samples`` are used.
    """
    window = smoothed[-config.window_samples:]
    origin = window[-1].copy()
    relative = window - origin
    lags = config.delay_lags
    lift = cached_lift(config.lifting, lags, config.ts, bool(config.constant_observable))
    index = _delay_index(relative.shape[0], lags)
    psi = lift.transform(relative[index].reshape(index.shape[0], -1))
    kappa = config.kappa_samples
    if config.snapshots == 'all':
        psi_x, psi_y, exponent = psi[:-1], psi[1:], None
    elif config.snapshots == 'strided':
        psi_x, psi_y, exponent = psi[:-kappa], psi[kappa:], 1.0 / kappa
    else:
        snapshots = psi[::-1][::kappa][:int(config.history_vectors)][::-1]
        psi_x, psi_y, exponent = snapshots[:-1], snapshots[1:], 1.0 / kappa
    if psi_x.shape[0] < 2:
        raise FitError(f'only {psi_x.shape[0]} snapshot pair(s)')
    operator_t, singular_values = _truncated_regression(psi_x, psi_y, int(config.rank),
                                                        config.rcond)
    operator_kappa = operator_t.T
    operator = operator_kappa if exponent is None else fractional_power(operator_kappa, exponent)
    if not np.all(np.isfinite(operator)):
        raise FitError('Koopman operator is not finite')
    rollout_matrix, rollout_offset = _rollout_map(operator, lift, lags, config.rollout)
    return KoopmanModel(operator=operator, operator_kappa=operator_kappa,
                        rollout_matrix=rollout_matrix, rollout_offset=rollout_offset,
                        origin=origin, singular_values=singular_values)


def _rollout_map(operator: NDArray[np.float64], lift: LinearLift, lags: tuple[int, ...],
                 rollout: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The affine map s' = F s + g that one rollout step applies to the rollout state s.

    'lifted': s = theta and theta' = psi^-1(K psi(theta)) (psi is affine, so this is affine).
    'shift': s = [p(k); p(k-1); ...; p(k - max lag)], the newest position is the first block of
    psi^-1(K psi(theta(s))) and the others shift by one sample, so the delayed blocks stay the
    positions they are.
    """
    n_theta = lift.state_dim
    step_matrix = operator[:n_theta] @ lift.matrix
    step_offset = operator[:n_theta] @ lift.offset
    if rollout == 'lifted':
        return step_matrix, step_offset
    n_state = 3 * (max(lags) + 1)
    selection = np.zeros((n_theta, n_state))
    for block, lag in enumerate(lags):
        selection[3 * block:3 * block + 3, 3 * lag:3 * lag + 3] = np.eye(3)
    rollout_matrix = np.zeros((n_state, n_state))
    rollout_matrix[:3] = step_matrix[:3] @ selection
    rollout_matrix[3:, :-3] = np.eye(n_state - 3)
    rollout_offset = np.zeros(n_state)
    rollout_offset[:3] = step_offset[:3]
    return rollout_matrix, rollout_offset


def rollout_state(smoothed: NDArray[np.float64], model: KoopmanModel, config: KoopmanConfig
                  ) -> NDArray[np.float64]:
    """The rollout state s of the newest sample of ``smoothed`` (L, 3), relative to the origin."""
    relative = smoothed - model.origin
    lags = config.delay_lags
    if config.rollout == 'lifted':
        return np.concatenate([relative[-1 - lag] for lag in lags])
    return relative[::-1][:max(lags) + 1].reshape(-1)


def rollout(model: KoopmanModel, state: NDArray[np.float64], steps: int, config: KoopmanConfig
            ) -> NDArray[np.float64]:
    """Roll the model out ``steps`` times from ``state``; raise FitError if it is not finite.

    The affine recursion s_mu = F s_{mu-1} + g is evaluated by doubling on the augmented matrix
    M = [[F, g], [0, 1]]: from the states 1..m and M^m, the states m+1..2m are M^m times them, so
    a 15-step rollout takes 4 doublings instead of 15 dependent steps (this is the cheaper form
    for the small lifted state; the long shift state is stepped directly).

    Returns (steps, 3) absolute positions [m].
    """
    matrix, offset = model.rollout_matrix, model.rollout_offset
    size = matrix.shape[0]
    if size <= _DOUBLING_MAX_STATE:
        augmented = np.zeros((size + 1, size + 1))
        augmented[:size, :size] = matrix
        augmented[:size, size] = offset
        augmented[size, size] = 1.0
        states = augmented @ np.append(state, 1.0)[:, None]
        power = augmented
        while states.shape[1] < steps:
            states = np.hstack([states, power @ states])
            if states.shape[1] < steps:
                power = power @ power
        predictions = states[:3, :steps].T + model.origin
    else:
        predictions = np.empty((steps, 3))
        for step in range(steps):
            state = matrix @ state + offset
            predictions[step] = state[:3]
        predictions += model.origin
    if not np.all(np.isfinite(predictions)):
        raise FitError('rollout is not finite')
    return predictions


def check_speed(last_position: NDArray[np.float64], predictions: NDArray[np.float64], ts: float,
                max_speed_m_s: float) -> None:
    """Raise FitError if any predicted step is faster than ``max_speed_m_s``."""
    steps = np.empty_like(predictions)
    steps[0] = predictions[0] - last_position
    np.subtract(predictions[1:], predictions[:-1], out=steps[1:])
    fastest = math.sqrt(float(np.einsum('ij,ij->i', steps, steps).max())) / ts
    if fastest > max_speed_m_s:
        raise FitError(f'rollout speed {fastest:.3g} m/s exceeds max_speed_m_s = '
                       f'{max_speed_m_s:g}')


def constant_velocity_forecast(history: NDArray[np.float64], steps: int, ts: float, *,
                               window: int = 6, max_speed_m_s: float = math.inf
                               ) -> NDArray[np.float64]:
    """Extrapolate a least-squares line fit of the newest ``window`` samples; (steps, 3).

    With a single sample this is the constant-position prediction. The fitted speed is capped
    at ``max_speed_m_s``.
    """
    recent = history[-window:]
    count = recent.shape[0]
    if count < 2:
        return np.repeat(recent[-1:], steps, axis=0)
    times = (np.arange(count) - (count - 1)) * ts
    centred_t = times - times.mean()
    velocity = centred_t @ (recent - recent.mean(axis=0)) / (centred_t @ centred_t)
    speed = float(np.linalg.norm(velocity))
    if speed > max_speed_m_s:
        velocity *= max_speed_m_s / speed
    position_now = recent.mean(axis=0) + velocity * (0.0 - times.mean())
    ahead = ts * np.arange(1, steps + 1)[:, None]
    return position_now + ahead * velocity


def _fallback(history: NDArray[np.float64], steps: int, config: KoopmanConfig, reason: str
              ) -> Forecast:
    """Constant velocity when two or more samples exist, else constant position."""
    positions = constant_velocity_forecast(history, steps, config.ts,
                                           window=int(config.fallback_window),
                                           max_speed_m_s=config.max_speed_m_s)
    method = 'constant_velocity' if history.shape[0] >= 2 else 'constant_position'
    return Forecast(positions=positions, method=method, fallback_reason=reason)


def _smoothed_window(history: NDArray[np.float64], config: KoopmanConfig) -> NDArray[np.float64]:
    window = history[-config.window_samples:]
    return smooth(window, int(config.savgol_window), int(config.savgol_polyorder))


def koopman_forecast(history: ArrayLike, steps: int, config: KoopmanConfig) -> Forecast:
    """Fit on ``history`` (N, 3) sampled every ``config.ts`` and predict ``steps`` ahead.

    Raises ValueError for bad input; falls back (and says why) when the fit is unusable.
    """
    history = as_history(history)
    steps = check_steps(steps)
    if history.shape[0] < config.min_samples:
        return _fallback(history, steps, config, f'insufficient history: {history.shape[0]} '
                         f'samples, a fit needs {config.min_samples}')
    smoothed = _smoothed_window(history, config)
    try:
        model = fit_koopman(smoothed, config)
        predictions = rollout(model, rollout_state(smoothed, model, config), steps, config)
        check_speed(smoothed[-1], predictions, config.ts, config.max_speed_m_s)
    except (FitError, np.linalg.LinAlgError) as error:
        return _fallback(history, steps, config, f'unusable fit: {error}')
    return Forecast(positions=predictions, method='koopman')


@dataclass
class KoopmanPredictor:
    """Incremental Koopman predictor for one obstacle, as the MPC node uses it.

    ``update(t, position)`` appends a sample every Ts, ``refit()`` recomputes K (the node calls it
    every T_kappa = 1 s), ``predict(steps)`` rolls the latest K out from the newest samples.

    Attributes
    ----------
    config: the predictor's parameters.
    model: the last usable fit, or None.
    fallback_reason: why the last refit or prediction fell back, or None.
    """

    config: KoopmanConfig = field(default_factory=KoopmanConfig)
    model: KoopmanModel | None = field(default=None, init=False)
    fallback_reason: str | None = field(default='not fitted yet', init=False)
    _times: deque = field(init=False, repr=False)
    _positions: deque = field(init=False, repr=False)

    def __post_init__(self) -> None:
        capacity = self.config.window_samples
        self._times = deque(maxlen=capacity)
        self._positions = deque(maxlen=capacity)

    @property
    def operator(self) -> NDArray[np.float64] | None:
        """The fitted one-step Koopman operator K, or None."""
        return None if self.model is None else self.model.operator

    @property
    def sample_count(self) -> int:
        """Samples in the buffer."""
        return len(self._positions)

    def reset(self) -> None:
        """Forget the history and the fit."""
        self._times.clear()
        self._positions.clear()
        self.model = None
        self.fallback_reason = 'not fitted yet'

    def update(self, t: float, position: ArrayLike) -> None:
        """Append the position (3,) [m] observed at time t [s]; t must increase.

        A gap longer than ``config.max_gap_s`` starts a new history (and drops the fit).
        """
        position = as_position(position)
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f't: expected a finite time, got {t}')
        if self._times and t <= self._times[-1]:
            raise ValueError(f't: expected a time after the last sample {self._times[-1]} s, '
                             f'got {t} s')
        if self._times and t - self._times[-1] > self.config.max_gap_s:
            self.reset()
            self.fallback_reason = 'history restarted after a gap'
        self._times.append(t)
        self._positions.append(position)

    def history(self) -> NDArray[np.float64]:
        """The buffered positions resampled every Ts, ending at the newest sample; (L, 3)."""
        times = np.fromiter(self._times, dtype=np.float64, count=len(self._times))
        positions = np.array(self._positions, dtype=np.float64).reshape(-1, 3)
        if times.size < 2:
            return positions
        ts = self.config.ts
        steps = np.diff(times)
        if np.all(np.abs(steps - ts) < 0.25 * ts):
            return positions
        count = int(math.floor((times[-1] - times[0]) / ts + 1e-9)) + 1
        grid = times[-1] - ts * np.arange(count - 1, -1, -1)
        return np.column_stack([np.interp(grid, times, positions[:, axis]) for axis in range(3)])

    def refit(self) -> bool:
        """Refit K on the buffer; True if the fit is usable (else the old fit is dropped)."""
        history = self.history() if self._positions else np.empty((0, 3))
        if history.shape[0] < self.config.min_samples:
            self.model = None
            self.fallback_reason = (f'insufficient history: {history.shape[0]} samples, a fit '
                                    f'needs {self.config.min_samples}')
            return False
        try:
            self.model = fit_koopman(_smoothed_window(history, self.config), self.config)
        except (FitError, np.linalg.LinAlgError) as error:
            self.model = None
            self.fallback_reason = f'unusable fit: {error}'
            return False
        self.fallback_reason = None
        return True

    def predict(self, steps: int) -> NDArray[np.float64]:
        """Predicted positions (steps, 3) [m] at the next ``steps`` samples after the newest one.

        Falls back to constant velocity (or constant position) without a usable fit, and when
        the rollout is not physical; ``fallback_reason`` says which. Raises ValueError with no
        sample at all.
        """
        steps = check_steps(steps)
        if not self._positions:
            raise ValueError('predict: no sample yet; call update(t, position) first')
        history = self.history()
        if self.model is None:
            reason = self.fallback_reason or 'no usable fit'
            return _fallback(history, steps, self.config, reason).positions
        smoothed = _smoothed_window(history, self.config)
        try:
            predictions = rollout(self.model, rollout_state(smoothed, self.model, self.config),
                                  steps, self.config)
            check_speed(smoothed[-1], predictions, self.config.ts, self.config.max_speed_m_s)
        except FitError as error:
            self.fallback_reason = f'unusable rollout: {error}'
            return _fallback(history, steps, self.config, self.fallback_reason).positions
        self.fallback_reason = None
        return predictions

