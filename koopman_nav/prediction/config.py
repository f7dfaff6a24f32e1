"""
Parameters of the Koopman predictor: one frozen, validated dataclass and its presets.

Two presets fill whatever is not given explicitly:

- ``'paper'``, the pipeline of Bueno et al. as written: O = 10 snapshot vectors 1 s apart, the
  delay embedding [p(k), p(k-3), p(k-6)], the psi_pva lift, K_tilde = O[:, 1:] pinv(O[:, :-1]),
  K = K_tilde^(Ts / T_kappa), the lifted recursive rollout;
- ``'default'``, the configuration the prediction benchmark measured best
  (docs/design/prediction.md, "The default preset"): every consecutive pair of a 25-vector
  window is a snapshot, so K is fitted at Ts with no fractional power; a seven-lag embedding
  1 s apart; a rank-5 truncated pseudo-inverse; a constant observable; and an online choice
  of the lag spacing and smoothing window by validation on the predictor's own buffer.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
import functools
import itertools
import math
import numbers
from typing import Any

from koopman_nav.parameters import group
from koopman_nav.prediction.mixture import expert_names
from koopman_nav.prediction.observables import LIFTING_NAMES, make_lift
from koopman_nav.validation import integer, integer_tuple, number_tuple, one_of, positive

PRESETS = ('default', 'paper')
SNAPSHOT_MODES = ('all', 'kappa', 'strided')
ROLLOUT_MODES = ('lifted', 'shift')
_FEWEST_PAIRS = 2  # [-] snapshot pairs the least-squares fit needs at the very least
_MAX_FIT_SAMPLES = 10000  # [samples] bound of min_fit_samples and warmup_min_samples

# The default of the fields a preset sets (typed Any: after __post_init__ the field holds a
# value of its declared type).
FROM_PRESET: Any = None
# Fields a preset sets; anything given explicitly beside the preset overrides it.
_PRESET_VALUES: dict[str, dict[str, object]] = {
    'paper': {
        'history_vectors': 10, 'delay_lags': (0, 3, 6), 'lifting': 'pva',
        'constant_observable': False, 'snapshots': 'kappa', 'rank': 0, 'rollout': 'lifted',
        'savgol_window': 11, 'savgol_polyorder': 3, 'max_eigen_phase_rad': math.pi,
        'max_growth_per_s': math.inf, 'select_lag_spacings': (), 'select_savgol_windows': (),
        'select_ranks': (), 'select_constant_velocity': False, 'warmup_lags': (),
        'warmup_ranks': (), 'warmup_min_samples': 0, 'mixture_cv_windows': (),
        'mixture_position_windows': (), 'mixture_damping_s': ()},
    'default': {
        'history_vectors': 25, 'delay_lags': (0, 5, 10, 15, 20, 25, 30), 'lifting': 'p',
        'constant_observable': True, 'snapshots': 'all', 'rank': 5, 'rollout': 'lifted',
        'savgol_window': 11, 'savgol_polyorder': 3, 'max_eigen_phase_rad': 0.75 * math.pi,
        'max_growth_per_s': 1.1, 'select_lag_spacings': (), 'select_savgol_windows': (),
        'select_ranks': (), 'select_constant_velocity': False, 'warmup_lags': (0, 3, 6),
        'warmup_ranks': (3, 5), 'warmup_min_samples': 12, 'mixture_cv_windows': (6, 10),
        'mixture_position_windows': (1, 3), 'mixture_damping_s': (1.0, 2.0, 4.0)},
}


@dataclass(frozen=True)
class KoopmanConfig:
    """
    Parameters of the Koopman predictor; ``preset`` fills the fields left as None.

    Attributes
    ----------
    preset: 'default' (measured best) or 'paper' (the paper's literal pipeline).
    ts: sampling period of the position history [s] (the paper: Ts = 0.2 s).
    koopman_period_s: spacing T_kappa of the paper's snapshot vectors [s] (the paper: 1 s),
        rounded to a whole number of samples (:attr:`kappa_samples`).
    history_vectors: O, the number of T_kappa-spaced state vectors in the buffer (the paper:
        5..25). The buffer holds (O - 1) T_kappa / Ts + max(delay_lags) + 1 samples, whatever
        the snapshot mode.
    delay_lags: lags [samples] of the delay embedding theta, starting at 0 (the paper: 0, 3, 6).
    lifting: 'p', 'pv' or 'pva' (see :mod:`koopman_nav.prediction.observables`).
    constant_observable: append the observable 1 to psi.
    snapshots: 'kappa' (O vectors T_kappa apart, K = K_tilde^(Ts/T_kappa), the paper), 'all'
        (every consecutive pair at Ts, K fitted directly), or 'strided' (every pair
        ``stride_samples`` apart, then K = K_tilde^(1/stride_samples)).
    stride_samples: snapshot spacing [samples] of the 'strided' mode; 0 means T_kappa / Ts.
    max_eigen_phase_rad: largest |phase| [rad] an eigenvalue of K_tilde may have when a
        fractional power is taken; beyond it the motion turns too fast for the snapshot spacing
        (the principal root would alias it) and the fit is unusable; pi turns the check off.
    max_growth_per_s: largest growth factor per second of the fitted dynamics, i.e. the
        spectral radius of the one-step rollout map may be at most max_growth_per_s ** ts; a
        faster-growing fit (noise fitted as an unstable mode) is unusable. inf turns it off.
    rank: truncation rank of the pseudo-inverse (projected DMD); 0 keeps every singular value
        above ``rcond``.
    rcond: relative cut-off of small singular values. The fit works on the Gram matrix, which
        resolves singular values down to about 1e-8 of the largest: smaller ones are rounding.
    rollout: 'lifted' (the paper: theta_mu = psi^-1(K psi(theta_{mu-1}))) or 'shift' (predict
        the newest position only and shift the delayed ones, which are known or predicted).
    savgol_window: Savitzky-Golay window [samples], odd; 0 or 1 turns smoothing off.
    savgol_polyorder: Savitzky-Golay polynomial order.
    select_lag_spacings: candidate spacings [samples] of the delay lags (spacing s gives the
        lags 0, s, 2 s, ... in the same number); with ``select_savgol_windows`` and
        ``select_ranks``, the grid the predictor validates online. The configured
        ``delay_lags``, ``savgol_window`` and ``rank`` are always candidates, and first; when
        the grid holds nothing else there is no selection.
    select_savgol_windows: candidate Savitzky-Golay windows [samples].
    select_ranks: candidate truncation ranks (0: no truncation). The default validates rank 5
        only (why: docs/design/prediction.md, "Candidate ranks").
    select_constant_velocity: also validate the constant-velocity prediction, and use it when
        it predicts the buffer's newer samples better than every Koopman candidate (motion
        that no linear model of the buffer explains, such as random turns).
    warmup_lags: delay lags [samples] used while the history is too short for ``delay_lags``
        (a newly seen obstacle): the shorter embedding fits from ``warmup_min_samples`` (2.2 s)
        instead of 11.4 s of history, and beats constant velocity long before the full one can
        fit (docs/design/prediction.md, "Warm-up"). Empty: constant velocity until the
        history is long enough.
    warmup_ranks: truncation ranks of the warm-up fit, the first tried first: they are
        validated like the grid once the history holds a validation horizon beyond
        ``warmup_min_samples``, and before that each is tried in this order until one is
        usable. Empty: the warm-up fits at ``rank``. Rank 3 (one rotation and the constant)
        fits a circle or a line from few samples, where the rank-5 fit of a short noisy
        history often has a growing mode (docs/design/prediction.md, "Warm-up ranks").
    warmup_min_samples: fewest samples with which the warm-up fit is attempted; 0 means the
        warm-up lags' own minimum (``min_samples``: 21 for lags 0, 3, 6).
    warmup_refit_every_sample: during the warm-up, :class:`KoopmanPredictor` refits before a
        prediction whenever samples arrived since its last fit, instead of only when refit()
        is called (every T_kappa): a fit on a dozen samples changes with each one
        (docs/design/prediction.md, "Warm-up refits").
    min_fit_samples: fewest samples with which a fit of this configuration is attempted; 0
        means max(delay_lags) + T_kappa / Ts + the lift dimension (set by the warm-up to
        ``warmup_min_samples``).
    validation_steps: horizon [samples] of the validation of the candidates.
    validation_origins: number of validation origins, ``validation_steps`` apart, newest first.
    validation_min_samples: fewest samples of history before a validation origin for it to be
        scored (besides the candidate's ``min_samples``): a warm-up fit validated on a dozen
        samples ranks its candidates by chance (docs/design/prediction.md, "Validation
        start").
    selection_margin: relative validation-RMSE improvement another candidate needs to replace
        the first (the configured lags and smoothing window).
    selection_period_s: how often [s] :class:`KoopmanPredictor` repeats the selection; a
        single-shot :func:`koopman_forecast` selects on every call.
    max_speed_m_s: top speed of an obstacle [m/s]; a rollout faster than this is unusable.
    fallback_window: samples of the least-squares line fit of the constant-velocity fallback.
    max_gap_s: a gap in the history longer than this [s] starts a new history.
    mixture_cv_windows: windows [samples] of the constant-velocity experts aggregated online with
        the Koopman prediction (:mod:`koopman_nav.prediction.mixture`); with the two lists below
        empty, the Koopman prediction is used alone (it still gets a radius).
    mixture_position_windows: windows [samples] of the constant-position experts (mean of the
        newest w samples).
    mixture_damping_s: time constants [s] of the damped-velocity experts (the
        ``fallback_window`` line fit, its velocity decaying with the lead time).
    mixture_steps: horizon [samples] over which forecasts are scored and weighted; longer
        predictions reuse the last step's weights.
    mixture_forgetting: per-sample forgetting factor of the experts' squared errors.
    mixture_sharpness: eta of the weights exp(-eta (mse / best mse - 1)).
    mixture_floor_m: error [m] added in quadrature to every mean error, so that experts at the
        rounding level tie instead of being ranked by it.
    mixture_replay_samples: a single-shot :func:`koopman_forecast` replays the predictor over
        this many of the newest samples (refit every T_kappa, a prediction every sample), so its
        weights and radius come from its own forecasts as in the streaming predictor.
    coverage: target probability that the true position lies within the radius of a step.
    conformal_window: newest residuals per step kept for the radius.
    conformal_min_residuals: fewest residuals for a step's own quantile; a step with fewer
        scales the longest step that has them.
    radius_prior_speed_m_s: radius growth [m/s] before any residual exists (a new track).
    noise_savgol_window: window [samples] of the Savitzky-Golay fit (order
        ``savgol_polyorder``) whose residual estimates the measurement noise, which is taken
        out of the radius (the residuals are against noisy samples); 0: not taken out.
    conformal_adaptation: gamma of adaptive conformal inference: each scored step moves its
        quantile level by gamma (miss - (1 - coverage)), so that the share of misses follows
        the target when the motion changes character; 0: the fixed level ``coverage``.
    radius_noise_factor: multiple of the estimated noise variance taken out of each squared
        quantile (why 4.5: docs/design/prediction.md, "Radius noise factor").

    """

    preset: str = 'default'
    ts: float = 0.2
    koopman_period_s: float = 1.0
    history_vectors: int = FROM_PRESET
    delay_lags: tuple[int, ...] = FROM_PRESET
    lifting: str = FROM_PRESET
    constant_observable: bool = FROM_PRESET
    snapshots: str = FROM_PRESET
    stride_samples: int = 0
    max_eigen_phase_rad: float = FROM_PRESET
    max_growth_per_s: float = FROM_PRESET
    rank: int = FROM_PRESET
    rcond: float = 1e-6
    rollout: str = FROM_PRESET
    savgol_window: int = FROM_PRESET
    savgol_polyorder: int = FROM_PRESET
    select_lag_spacings: tuple[int, ...] = FROM_PRESET
    select_savgol_windows: tuple[int, ...] = FROM_PRESET
    select_ranks: tuple[int, ...] = FROM_PRESET
    select_constant_velocity: bool = FROM_PRESET
    warmup_lags: tuple[int, ...] = FROM_PRESET
    warmup_ranks: tuple[int, ...] = FROM_PRESET
    warmup_min_samples: int = FROM_PRESET
    warmup_refit_every_sample: bool = True
    min_fit_samples: int = 0
    validation_steps: int = 15
    validation_origins: int = 3
    validation_min_samples: int = 27
    selection_period_s: float = 5.0
    selection_margin: float = 0.05
    max_speed_m_s: float = 15.0
    fallback_window: int = 6
    max_gap_s: float = 1.0
    mixture_cv_windows: tuple[int, ...] = FROM_PRESET
    mixture_position_windows: tuple[int, ...] = FROM_PRESET
    mixture_damping_s: tuple[float, ...] = FROM_PRESET
    mixture_steps: int = 15
    mixture_forgetting: float = 0.97
    mixture_sharpness: float = 5.0
    mixture_floor_m: float = 1e-3
    mixture_replay_samples: int = 50
    coverage: float = 0.9
    conformal_window: int = 50
    conformal_min_residuals: int = 10
    radius_prior_speed_m_s: float = 2.0
    noise_savgol_window: int = 7
    conformal_adaptation: float = 0.01
    radius_noise_factor: float = 4.5

    def __hash__(self) -> int:
        """Hash of the fields, computed once (configs key several caches on the hot path)."""
        cached = self.__dict__.get('_hash')
        if cached is None:
            cached = hash(tuple(getattr(self, f.name) for f in fields(self)))
            object.__setattr__(self, '_hash', cached)
        return cached

    def __getstate__(self) -> dict[str, object]:
        """Pickle the fields only: string hashes differ between processes."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __post_init__(self) -> None:
        one_of(self.preset, 'preset', PRESETS)
        for name, value in _PRESET_VALUES[self.preset].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name in ('delay_lags', 'select_lag_spacings', 'select_savgol_windows',
                     'select_ranks', 'warmup_lags', 'warmup_ranks', 'mixture_cv_windows',
                     'mixture_position_windows'):
            object.__setattr__(self, name, integer_tuple(getattr(self, name), name))
        for name in ('history_vectors', 'stride_samples', 'rank', 'savgol_window',
                     'savgol_polyorder', 'validation_steps', 'validation_origins',
                     'fallback_window', 'warmup_min_samples', 'min_fit_samples',
                     'validation_min_samples', 'mixture_steps', 'mixture_replay_samples',
                     'conformal_window', 'conformal_min_residuals', 'noise_savgol_window'):
            object.__setattr__(self, name, integer(getattr(self, name), name))
        object.__setattr__(self, 'mixture_damping_s',
                           number_tuple(self.mixture_damping_s, 'mixture_damping_s', positive))
        object.__setattr__(self, 'constant_observable', bool(self.constant_observable))
        object.__setattr__(self, 'select_constant_velocity',
                           bool(self.select_constant_velocity))
        object.__setattr__(self, 'warmup_refit_every_sample',
                           bool(self.warmup_refit_every_sample))
        for name in ('ts', 'koopman_period_s', 'max_speed_m_s', 'max_gap_s', 'rcond',
                     'selection_period_s', 'max_eigen_phase_rad', 'mixture_sharpness',
                     'mixture_floor_m', 'radius_prior_speed_m_s', 'radius_noise_factor'):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        integer(self.history_vectors, 'history_vectors', 2, 100)
        integer(self.stride_samples, 'stride_samples', 0, 1000)
        integer(self.rank, 'rank', 0, 1000)
        integer(self.savgol_window, 'savgol_window', 0, 1001)
        integer(self.savgol_polyorder, 'savgol_polyorder', 0, 10)
        integer(self.validation_steps, 'validation_steps', 1, 1000)
        integer(self.validation_origins, 'validation_origins', 1, 20)
        integer(self.validation_min_samples, 'validation_min_samples', 0, _MAX_FIT_SAMPLES)
        integer(self.fallback_window, 'fallback_window', 2, 1000)
        integer(self.mixture_steps, 'mixture_steps', 1, 1000)
        integer(self.mixture_replay_samples, 'mixture_replay_samples', 0, _MAX_FIT_SAMPLES)
        integer(self.conformal_window, 'conformal_window', 1, _MAX_FIT_SAMPLES)
        integer(self.noise_savgol_window, 'noise_savgol_window', 0, 1001)
        integer(self.conformal_min_residuals, 'conformal_min_residuals', 1,
                self.conformal_window)
        for name in ('mixture_cv_windows', 'mixture_position_windows'):
            if any(not 1 <= window <= 1000 for window in getattr(self, name)):
                raise ValueError(f'{name}: expected integers in 1..1000, got '
                                 f'{getattr(self, name)}')
        if any(window < 2 for window in self.mixture_cv_windows):
            raise ValueError(f'mixture_cv_windows: expected integers >= 2, got '
                             f'{self.mixture_cv_windows}')
        if not 0.0 <= self.conformal_adaptation < 1.0:
            raise ValueError(f'conformal_adaptation: expected a number in [0, 1), got '
                             f'{self.conformal_adaptation}')
        for name in ('mixture_forgetting', 'coverage'):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f'{name}: expected a number in (0, 1), got '
                                 f'{getattr(self, name)}')
        if not 0.0 <= self.selection_margin < 1.0:
            raise ValueError(f'selection_margin: expected a number in [0, 1), got '
                             f'{self.selection_margin}')
        growth = self.max_growth_per_s
        if isinstance(growth, bool) or not isinstance(growth, numbers.Real) or not growth >= 1.0:
            raise ValueError(f'max_growth_per_s: expected a number >= 1 (inf: no limit), got '
                             f'{growth!r}')
        object.__setattr__(self, 'max_growth_per_s', float(growth))
        if self.max_eigen_phase_rad > math.pi:
            raise ValueError(f'max_eigen_phase_rad: expected a number in (0, pi], got '
                             f'{self.max_eigen_phase_rad}')
        for name, allowed in (('lifting', LIFTING_NAMES), ('snapshots', SNAPSHOT_MODES),
                              ('rollout', ROLLOUT_MODES)):
            one_of(getattr(self, name), name, allowed)
        for name in ('select_ranks', 'warmup_ranks'):
            if any(rank < 0 for rank in getattr(self, name)):
                raise ValueError(f'{name}: expected integers >= 0, got {getattr(self, name)}')
        _check_fit_samples('min_fit_samples', self.min_fit_samples, self.delay_lags)
        _check_fit_samples('warmup_min_samples', self.warmup_min_samples,
                           self.warmup_lags or self.delay_lags)
        if any(spacing < 1 for spacing in self.select_lag_spacings):
            raise ValueError(f'select_lag_spacings: expected integers >= 1, got '
                             f'{self.select_lag_spacings}')
        make_lift(self.lifting, self.delay_lags, self.ts, self.constant_observable)
        if self.warmup_lags:
            make_lift(self.lifting, self.warmup_lags, self.ts, self.constant_observable)

    @classmethod
    def from_options(cls, **options: Any) -> 'KoopmanConfig':
        """Build a config from keyword options (``preset`` plus any field), naming unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f'unknown Koopman option(s) {unknown}; expected some of '
                             f'{sorted(known)}')
        options = {key: tuple(value) if isinstance(value, list) else value
                   for key, value in options.items()}
        try:
            return _cached_config(tuple(sorted(options.items())))
        except TypeError:  # an unhashable option value: let the constructor name it
            return cls(**options)

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'prediction'
                        ) -> 'KoopmanConfig':
        """Build a config from flat ROS-style parameters, e.g. {'prediction.rank': 5, ...}."""
        return cls.from_options(**group(parameters, prefix))

    @functools.cached_property  # read on every period: computed once
    def kappa_samples(self) -> int:
        """
        T_kappa / Ts rounded to a whole number of samples (at least 1): the snapshot spacing.

        Any Ts works: with Ts = 0.4 s and T_kappa = 1 s the snapshots are 2 samples (0.8 s) apart.
        """
        return max(1, int(round(self.koopman_period_s / self.ts)))

    @functools.cached_property  # read on every period: computed once
    def window_samples(self) -> int:
        """Return the samples of history one fit uses (the newest ones)."""
        return self.kappa_samples * (self.history_vectors - 1) + max(self.delay_lags) + 1

    @property
    def window_s(self) -> float:
        """Time span [s] of the history one fit uses."""
        return (self.window_samples - 1) * self.ts

    @functools.cached_property  # read on every period: computed once
    def min_samples(self) -> int:
        """Fewest samples with which a fit is attempted (else the predictor falls back)."""
        if self.snapshots == 'kappa':
            return self.window_samples
        if self.min_fit_samples:
            return self.min_fit_samples
        lift_dim = 3 * len(self.delay_lags) + int(self.constant_observable)
        return max(self.delay_lags) + self.kappa_samples + lift_dim

    @property
    def expert_names(self) -> tuple[str, ...]:
        """Return the experts of the online mixture, the Koopman prediction first."""
        return expert_names(self.mixture_cv_windows, self.mixture_position_windows,
                            self.mixture_damping_s)

    @property
    def selects(self) -> bool:
        """Tell whether the predictor chooses among candidate configurations online."""
        return self.select_constant_velocity or len(_candidates(self)) > 1

    def for_history(self, samples: int) -> 'KoopmanConfig':
        """
        Return the configuration to use with ``samples`` of history.

        This one, or while the history is shorter than it needs, the warm-up one
        (``warmup_lags``, ``warmup_ranks`` as its only candidates, at least
        ``warmup_min_samples``).
        """
        if samples >= self.min_samples or not self.warmup_lags:
            return self
        return _warmup(self)

    def candidates(self) -> tuple['KoopmanConfig', ...]:
        """
        Return the configurations the online selection validates (this one without selection).

        Candidate lags keep the number of lags: spacing s gives (0, s, 2 s, ...).
        """
        candidates = _candidates(self)
        return candidates if len(candidates) > 1 else (self,)


@functools.lru_cache(maxsize=64)
def _candidates(config: KoopmanConfig) -> tuple[KoopmanConfig, ...]:
    """
    Return the grid of lag spacings x smoothing windows x ranks, configured values first.

    Every candidate reads the same history as the configuration itself (its window_samples):
    longer lags leave room for fewer T_kappa-spaced vectors, so history_vectors shrinks to fit.
    """
    lag_count = len(config.delay_lags)
    lag_sets = [config.delay_lags] + [tuple(spacing * i for i in range(lag_count))
                                      for spacing in config.select_lag_spacings]
    windows = [config.savgol_window] + list(config.select_savgol_windows)
    ranks = [config.rank] + list(config.select_ranks)
    samples = config.window_samples
    candidates = []
    for lags, window, rank in itertools.product(dict.fromkeys(lag_sets), dict.fromkeys(windows),
                                                dict.fromkeys(ranks)):
        room = (samples - max(lags) - 1) // config.kappa_samples + 1
        vectors = min(config.history_vectors, room)
        if vectors < 2:
            continue
        candidates.append(replace(config, delay_lags=lags, savgol_window=window, rank=rank,
                                  history_vectors=vectors, select_lag_spacings=(),
                                  select_savgol_windows=(), select_ranks=(),
                                  select_constant_velocity=False))
    return tuple(candidates)


@functools.lru_cache(maxsize=64)
def _warmup(config: KoopmanConfig) -> KoopmanConfig:
    ranks = config.warmup_ranks or (config.rank,)
    return replace(config, delay_lags=config.warmup_lags, warmup_lags=(), select_lag_spacings=(),
                   select_savgol_windows=(), rank=ranks[0], select_ranks=ranks[1:],
                   warmup_ranks=(), min_fit_samples=config.warmup_min_samples,
                   warmup_min_samples=0)


@functools.lru_cache(maxsize=128)
def _cached_config(items: tuple[tuple[str, Any], ...]) -> KoopmanConfig:
    """Configs are frozen, so the validation of a repeated option set is done once."""
    return KoopmanConfig(**dict(items))


def _check_fit_samples(name: str, value: int, lags: tuple[int, ...]) -> None:
    """0, or enough samples for two snapshot pairs of the delay embedding ``lags``."""
    fewest = max(lags) + _FEWEST_PAIRS + 1
    if value != 0 and not fewest <= value <= _MAX_FIT_SAMPLES:
        raise ValueError(f'{name}: expected 0 or an integer in {fewest}..{_MAX_FIT_SAMPLES} '
                         f'(two snapshot pairs of the lags {lags}), got {value}')
