"""Obstacle-position prediction benchmark: the paper's Tables I/II and Figs. 4/5, and the targets.

Run ``python -m koopman_nav.bench.prediction [--quick] [--out DIR]``.  It writes ``report.md``,
``fig4_lifting.png`` and ``fig5_step_and_history.png`` to DIR (default ``results/prediction``)
and prints the report.

The benchmark reproduces the prediction evaluation of Bueno et al. ("Koopman-Based Dynamic
Environment Prediction for Safe UAV Navigation", Section V, Tables I and II, Figs. 4 and 5) on
synthetic trajectories and extends it with the protocol of the project's calibration study
(``prediction-calibration.md``, sections 1, 2, 5 and 6).  It only uses the public contract of
:mod:`koopman_nav.prediction`: :func:`forecast`, :class:`KoopmanConfig` and
:class:`KoopmanPredictor`.

Protocol, in short: each trajectory is sampled every Ts with iid Gaussian noise per axis (seeded
per run); at prediction instants 1 s apart, once the history buffer is full, every method gets
the same last samples and predicts N steps; the error of step mu is the Euclidean distance to
the noise-free position; per instant the RMSE, MAE and maximum over mu = 1..N are taken, and the
tables report their means over instants (and how many instants have a maximum above 5 m).
Everything that produces numbers is a separate function: trajectory catalogue
(:func:`trajectory_families`), evaluation (:func:`evaluate`), aggregation (:func:`summarize`),
timing (:func:`time_methods`), report (:func:`render_report`) and plots (:func:`plot_fig4`,
:func:`plot_fig5`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping, Sequence
import concurrent.futures
import contextlib
from dataclasses import dataclass, field, fields, replace
import functools
import importlib.metadata
from itertools import repeat
import math
import os
from pathlib import Path
import platform
import sys
import time
import zlib

from matplotlib.axes import Axes
from matplotlib.figure import Figure
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from koopman_nav.bench import trajectories as traj
from koopman_nav.prediction import forecast, KoopmanConfig, KoopmanPredictor, select_config


@dataclass(frozen=True)
class BenchConfig:
    """Every constant of the benchmark protocol (see :data:`FULL` and :data:`QUICK`).

    Attributes
    ----------
    ts_s : float
        Sample period of the measurements and of the predictions [s] (the paper: 0.2 s).
    duration_s : float
        Length of one run [s].
    horizon_steps : int
        Prediction horizon N [samples]; 15 steps are 3 s at Ts = 0.2 s.
    instant_spacing_s : float
        Time between two prediction instants [s] (the paper refits K every T_kappa = 1 s).
    history_margin_s : float
        Extra history [s] given beyond the longest window any method uses.
    noise_levels_m : tuple of float
        Standard deviations of the measurement noise per axis [m].
    paper_noise_m : float
        Noise of the paper's LiDAR [m]; Figs. 4 and 5 use it.
    target_noise_m : float
        Noise of the targets table [m].
    blowup_m : float
        An instant whose maximum error exceeds this [m] is counted as a blow-up.
    circle_radii_m, figure8_sizes_m, curve_speeds_m_s : tuple of float
        Grid of the circles (radius [m]) and figure-eights (half-size a [m]) times speed [m/s].
    line_speeds_m_s : tuple of float
        Speeds of the constant-velocity lines [m/s].
    accel_initial_speed_m_s : float
        Initial speed of the accelerating lines [m/s].
    accel_m_s2 : tuple of float
        Accelerations of the accelerating lines [m/s^2].
    helices : tuple of (float, float, float)
        (radius [m], horizontal speed [m/s], climb rate [m/s]) of each helix.
    random_seeds : tuple of int
        Seeds of the smooth random paths.
    runs_per_family : int
        Trajectories used per family, evenly spread over its list; 0 uses all of them.
    gp_instant_stride : int
        The GP predicts at one instant in ``gp_instant_stride`` only (it is slow).
    path_history_s : float
        Span of the measured history drawn in the path plot of Fig. 4 [s].
    history_vectors_sweep : tuple of int
        Values of the Koopman option ``history_vectors`` (O) for Fig. 5.
    liftings : tuple of str
        Values of the Koopman option ``lifting`` for Fig. 4.
    timing_rounds : int
        Interleaved timing rounds (every method once per round).
    timing_reps, timing_gp_reps : int
        Timed calls per round for the fast methods and for the GP.
    timing_warmup : int
        Untimed calls per method before each round's timed calls.
    timing_trajectory : Trajectory
        Trajectory whose noisy history (at the target noise) Table II is timed on.
    timing_sample_index : int
        Index of the last history sample used for timing (the history ends there).
    seed : int
        Base seed of the measurement noise; each run derives its own from its name.
    workers : int
        Worker processes for the accuracy runs (1 runs them in this process).
    circle_rmse_target_m, figure8_rmse_target_m : float
        Targets on the Koopman (default) RMSE on circles and figure-eights [m].
    koopman_time_target_ms : float
        Target on the median Koopman (default) fit + rollout time [ms].
    gp_speedup_target : float
        Target on the ratio of the GP to the Koopman (default) median time.
    """

    ts_s: float = 0.2
    duration_s: float = 150.0
    horizon_steps: int = 15
    instant_spacing_s: float = 1.0
    history_margin_s: float = 2.0
    noise_levels_m: tuple[float, ...] = (0.01, 0.05)
    paper_noise_m: float = 0.01
    target_noise_m: float = 0.05
    blowup_m: float = 5.0
    circle_radii_m: tuple[float, ...] = (2.0, 3.0, 5.0)
    figure8_sizes_m: tuple[float, ...] = (2.0, 3.0, 5.0)
    curve_speeds_m_s: tuple[float, ...] = (0.5, 1.0, 2.0)
    line_speeds_m_s: tuple[float, ...] = (1.0, 2.0)
    accel_initial_speed_m_s: float = 0.5
    accel_m_s2: tuple[float, ...] = (0.02, 0.04)
    helices: tuple[tuple[float, float, float], ...] = ((3.0, 1.0, 0.2), (2.0, 2.0, 0.3))
    random_seeds: tuple[int, ...] = (1, 2, 3)
    runs_per_family: int = 0
    gp_instant_stride: int = 2
    path_history_s: float = 8.0
    history_vectors_sweep: tuple[int, ...] = (5, 10, 15, 20, 25)
    liftings: tuple[str, ...] = ('p', 'pv', 'pva')
    timing_rounds: int = 5
    timing_reps: int = 300
    timing_gp_reps: int = 10
    timing_warmup: int = 20
    timing_trajectory: traj.Trajectory = traj.Gerono(half_size_m=3.0, mean_speed_m_s=1.0)
    timing_sample_index: int = 400
    seed: int = 20250611
    workers: int = 2
    circle_rmse_target_m: float = 0.06
    figure8_rmse_target_m: float = 0.16
    koopman_time_target_ms: float = 0.1
    gp_speedup_target: float = 200.0

    @property
    def instant_stride(self) -> int:
        """Samples between two prediction instants."""
        return int(round(self.instant_spacing_s / self.ts_s))


FULL = BenchConfig()
"""The full protocol (about 10 minutes on 2 cores, dominated by the GP)."""

QUICK = replace(FULL, duration_s=60.0, runs_per_family=2, gp_instant_stride=4, timing_rounds=3,
                timing_reps=100, timing_gp_reps=3, timing_warmup=5)
"""A reduced grid for smoke tests (under a minute on 2 cores)."""

PAPER_TABLE_I: dict[str, dict[str, tuple[float, float, float]]] = {
    'circle': {'GP': (0.23, 0.20, 0.38), 'Koopman': (0.17, 0.15, 0.27)},
    'gerono': {'GP': (0.55, 0.47, 0.99), 'Koopman': (0.47, 0.38, 0.93)},
}
"""The paper's Table I, RMSE / MAE / MaxErr [m] (horizon and aggregation not stated there)."""

PAPER_TABLE_II_MS: dict[str, float] = {'Koopman': 0.42, 'GP': 23.33}
"""The paper's Table II, average execution time [ms] (AMD Ryzen 9 3900X)."""

PAPER_FAMILIES = ('circle', 'gerono')
"""The trajectory families of the paper's evaluation (circle, planar figure-eight)."""

KOOPMAN_DEFAULT = 'Koopman (default)'
KOOPMAN_PAPER = 'Koopman (paper)'
GP = 'GP'
CV = 'constant velocity'
STREAMING = 'KoopmanPredictor (default)'
MAIN_LABELS = (KOOPMAN_DEFAULT, STREAMING, KOOPMAN_PAPER, GP, CV)
FIXED = 'Koopman (default, no selection)'
SELECTION = 'online selection alone'
STREAMING_METHOD = 'koopman_predictor'
"""Method name of the incremental predictor run as the MPC node runs it (see evaluate)."""
NO_SELECTION = {'select_lag_spacings': (), 'select_savgol_windows': (), 'select_ranks': (),
                'select_constant_velocity': False}
"""Koopman options that turn the online selection off (the configured lags and window)."""
PRESET_STYLES = {'paper': '--', 'default': '-'}
"""Koopman presets of Figs. 4 and 5 and their line styles."""


# ----------------------------------------------------------------------------------------------
# Trajectories and runs


def _spread(items: Sequence, count: int) -> tuple:
    """``count`` items evenly spread over ``items`` (all of them when count is 0 or too big)."""
    if count <= 0 or count >= len(items):
        return tuple(items)
    return tuple(items[int(i)] for i in np.linspace(0, len(items) - 1, count).round())


def trajectory_families(cfg: BenchConfig) -> dict[str, tuple[traj.Trajectory, ...]]:
    """The benchmark's trajectories by family.

    Parameters
    ----------
    cfg : BenchConfig
        Protocol constants (grids and ``runs_per_family``).

    Returns
    -------
    dict of str to tuple of Trajectory
        Family name to its trajectories, paper families first.
    """
    grid = [(size, speed) for size in cfg.circle_radii_m for speed in cfg.curve_speeds_m_s]
    eights = [(size, speed) for size in cfg.figure8_sizes_m for speed in cfg.curve_speeds_m_s]
    families: dict[str, list[traj.Trajectory]] = {
        'circle': [traj.Circle(radius_m=r, speed_m_s=v) for r, v in grid],
        'gerono': [traj.Gerono(half_size_m=a, mean_speed_m_s=v) for a, v in eights],
        'line': [traj.Line(speed_m_s=v) for v in cfg.line_speeds_m_s],
        'accel-line': [traj.AcceleratingLine(initial_speed_m_s=cfg.accel_initial_speed_m_s,
                                             acceleration_m_s2=a) for a in cfg.accel_m_s2],
        'helix': [traj.Helix(radius_m=r, speed_m_s=v, climb_rate_m_s=c)
                  for r, v, c in cfg.helices],
        'random': [traj.SmoothRandomPath(seed=s, duration_s=cfg.duration_s)
                   for s in cfg.random_seeds],
        'bernoulli': [traj.Bernoulli(half_size_m=a, mean_speed_m_s=v) for a, v in eights],
    }
    return {name: _spread(runs, cfg.runs_per_family) for name, runs in families.items()}


@dataclass(frozen=True)
class MethodSpec:
    """One predictor setting: a ``forecast`` method with its options.

    Attributes
    ----------
    label : str
        Name in the report.
    method : str
        ``forecast`` method ('koopman', 'gp' or 'constant_velocity').
    options : mapping
        Keyword options passed to ``forecast``.
    instant_stride : int
        The method predicts at every ``instant_stride``-th prediction instant of a run.
    """

    label: str
    method: str
    options: Mapping[str, object] = field(default_factory=dict)
    instant_stride: int = 1


def koopman_window_s(ts_s: float, **options: object) -> float:
    """``KoopmanConfig(ts=ts_s, **options).window_s`` [s], or NaN if the options are rejected.

    A rejected setting is not an error of the benchmark: it fails, and is reported, at every
    instant.
    """
    try:
        return float(KoopmanConfig(ts=ts_s, **options).window_s)
    except (TypeError, ValueError):
        return math.nan


def gp_window_s(ts_s: float) -> float | None:
    """Window of the GP [s]: the default Koopman window (None, all the history, if unknown)."""
    window_s = koopman_window_s(ts_s)
    return window_s if np.isfinite(window_s) else None


def main_methods(cfg: BenchConfig) -> tuple[MethodSpec, ...]:
    """The four methods of Table I; the GP gets the default Koopman window."""
    return (
        MethodSpec(KOOPMAN_DEFAULT, 'koopman', {'preset': 'default'}),
        MethodSpec(STREAMING, STREAMING_METHOD, {'preset': 'default'}),
        MethodSpec(KOOPMAN_PAPER, 'koopman', {'preset': 'paper'}),
        MethodSpec(GP, 'gp', {'window_s': gp_window_s(cfg.ts_s)}, cfg.gp_instant_stride),
        MethodSpec(CV, 'constant_velocity'),
    )


def lifting_label(preset: str, lifting: str) -> str:
    """Report label of a Fig. 4 setting."""
    return f'{preset} psi_{lifting}'


def history_label(preset: str, history_vectors: int) -> str:
    """Report label of a Fig. 5 setting."""
    return f'{preset} O={history_vectors}'


def lifting_methods(cfg: BenchConfig) -> tuple[MethodSpec, ...]:
    """Fig. 4 settings: every lifting function with both presets."""
    return tuple(MethodSpec(lifting_label(preset, lift), 'koopman',
                            {'preset': preset, 'lifting': lift})
                 for preset in PRESET_STYLES for lift in cfg.liftings)


def history_methods(cfg: BenchConfig) -> tuple[MethodSpec, ...]:
    """Fig. 5 settings: every history length O with both presets."""
    return tuple(MethodSpec(history_label(preset, count), 'koopman',
                            {'preset': preset, 'history_vectors': count})
                 for preset in PRESET_STYLES for count in cfg.history_vectors_sweep)


@dataclass(frozen=True)
class Run:
    """One sampled trajectory and the methods evaluated on it.

    Attributes
    ----------
    family : str
        Family name (a key of :func:`trajectory_families`).
    trajectory : Trajectory
        The noise-free trajectory.
    noise_std_m : float
        Measurement noise per axis [m].
    methods : tuple of MethodSpec
        Settings evaluated on this run.
    """

    family: str
    trajectory: traj.Trajectory
    noise_std_m: float
    methods: tuple[MethodSpec, ...]

    @property
    def name(self) -> str:
        """Unique run name, also the source of its noise seed."""
        return f'{self.trajectory.name} sigma={self.noise_std_m:g}'


def build_runs(cfg: BenchConfig) -> tuple[Run, ...]:
    """Every (trajectory, noise) run; the paper's families at the paper's noise get Figs. 4/5."""
    main, extra = main_methods(cfg), lifting_methods(cfg) + history_methods(cfg)
    runs = []
    for family, trajectories in trajectory_families(cfg).items():
        for noise in cfg.noise_levels_m:
            with_figures = family in PAPER_FAMILIES and noise == cfg.paper_noise_m
            methods = main + extra if with_figures else main
            runs += [Run(family, trajectory, noise, methods) for trajectory in trajectories]
    return tuple(runs)


def method_window_s(spec: MethodSpec, ts_s: float) -> float:
    """History span [s] a method uses: the Koopman or GP window (0 if none or unknown)."""
    if spec.method in ('koopman', STREAMING_METHOD):
        return float(np.nan_to_num(koopman_window_s(ts_s, **spec.options)))
    if spec.method == 'gp':
        return float(spec.options.get('window_s') or 0.0)
    return 0.0


def history_samples(cfg: BenchConfig, runs: Sequence[Run]) -> int:
    """Samples of history every method gets: the longest window plus the margin."""
    longest_s = max(method_window_s(spec, cfg.ts_s) for run in runs for spec in run.methods)
    return int(round((longest_s + cfg.history_margin_s) / cfg.ts_s)) + 1


def prediction_instants(cfg: BenchConfig, history_len: int, n_samples: int) -> NDArray[np.int_]:
    """Sample indices k of the prediction instants of a run of ``n_samples`` samples.

    The first instant has a full history (``history_len`` samples up to k); they are
    ``instant_stride`` samples apart, and the last leaves room for the horizon.
    """
    return np.arange(history_len - 1, n_samples - cfg.horizon_steps, cfg.instant_stride)


def sample_run(run: Run, cfg: BenchConfig
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Sample a run with its own seeded noise: (t [s] (M,), truth [m] (M, 3), measured (M, 3))."""
    rng = np.random.default_rng([cfg.seed, zlib.crc32(run.name.encode())])
    return traj.sample(run.trajectory, cfg.duration_s, cfg.ts_s, run.noise_std_m, rng)


# ----------------------------------------------------------------------------------------------
# Evaluation and aggregation


@dataclass(frozen=True)
class InstantErrors:
    """Errors of one method on one run.

    Attributes
    ----------
    instants : ndarray, shape (n,)
        Sample indices k of the instants the method predicted at.
    errors_m : ndarray, shape (n, N)
        e_mu = ||p_hat(k + mu) - p_true(k + mu)||_2 [m]; a row of NaN where the method failed.
    failures : int
        Instants where the method raised or returned a non-finite or mis-shaped array.
    first_failure : str
        Message of the first failure ('' if none).
    """

    instants: NDArray[np.int_]
    errors_m: NDArray[np.float64]
    failures: int = 0
    first_failure: str = ''

    def restricted(self, instants: NDArray[np.int_]) -> InstantErrors:
        """The rows at the given instants (those this method predicted at)."""
        keep = np.isin(self.instants, instants)
        return replace(self, instants=self.instants[keep], errors_m=self.errors_m[keep])


def evaluate(
    measured: NDArray[np.float64],
    truth: NDArray[np.float64],
    instants: NDArray[np.int_],
    spec: MethodSpec,
    *,
    steps: int,
    ts_s: float,
    history_len: int,
) -> InstantErrors:
    """Run one method at every instant and measure its errors against the noise-free truth.

    Parameters
    ----------
    measured : ndarray, shape (M, 3)
        Noisy positions [m], one every ``ts_s``.
    truth : ndarray, shape (M, 3)
        Noise-free positions [m].
    instants : ndarray, shape (n,)
        Sample indices k to predict at; needs k + steps < M.
    spec : MethodSpec
        The method and its options.
    steps : int
        Horizon N [samples].
    ts_s : float
        Sample period [s].
    history_len : int
        The method gets ``measured[k + 1 - history_len : k + 1]``.

    Returns
    -------
    InstantErrors
        Errors (n, N) [m]; failures are counted and leave a NaN row.
    """
    errors = np.full((instants.size, steps), np.nan)
    failures, first_failure = 0, ''
    streaming = _StreamingPredictor(measured, ts_s, spec.options) if (
        spec.method == STREAMING_METHOD) else None
    for row, k in enumerate(instants):
        history = measured[max(0, k + 1 - history_len):k + 1]
        try:
            if streaming is not None:
                predicted = streaming.predict_at(k, steps)
            else:
                predicted = forecast(history, steps, ts=ts_s, method=spec.method,
                                     **spec.options)
            predicted = np.asarray(predicted, dtype=np.float64)
            if predicted.shape != (steps, 3) or not np.all(np.isfinite(predicted)):
                raise ValueError(f'returned shape {predicted.shape}, finite: '
                                 f'{bool(np.all(np.isfinite(predicted)))}')
        except Exception as error:  # noqa: BLE001 - every failure is counted and reported
            failures += 1
            first_failure = first_failure or f'k={k}: {type(error).__name__}: {error}'
            continue
        errors[row] = np.linalg.norm(predicted - truth[k + 1:k + 1 + steps], axis=1)
    return InstantErrors(instants, errors, failures, first_failure)


class _StreamingPredictor:
    """A :class:`KoopmanPredictor` fed every sample of a run in order, as the MPC node feeds it.

    At each prediction instant (1 s apart, the node's T_kappa) it is refitted and predicts; its
    online selection runs at its own period (``selection_period_s``), not at every instant as in
    the single-shot :func:`forecast`.
    """

    def __init__(self, measured: NDArray[np.float64], ts_s: float,
                 options: Mapping[str, object]) -> None:
        self._measured = measured
        self._ts_s = ts_s
        self._predictor = KoopmanPredictor(KoopmanConfig.from_options(ts=ts_s, **options))
        self._fed = 0

    def predict_at(self, k: int, steps: int) -> NDArray[np.float64]:
        """Feed the samples up to k, refit, and predict ``steps`` ahead."""
        for index in range(self._fed, k + 1):
            self._predictor.update(index * self._ts_s, self._measured[index])
        self._fed = k + 1
        self._predictor.refit()
        return self._predictor.predict(steps)


def instant_metrics(errors_m: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per-instant metrics over the horizon.

    Parameters
    ----------
    errors_m : ndarray, shape (n, N)
        Errors e_mu [m] of n instants.

    Returns
    -------
    rmse, mae, max : ndarray, shape (n,)
        sqrt(mean_mu e^2), mean_mu e and max_mu e [m].
    """
    return (np.sqrt(np.mean(errors_m**2, axis=1)), np.mean(errors_m, axis=1),
            np.max(errors_m, axis=1))


@dataclass(frozen=True)
class Summary:
    """Aggregate of per-instant metrics over the instants of one or several runs.

    Attributes
    ----------
    rmse_m, mae_m, max_m : float
        Means over the scored instants of RMSE_i, MAE_i and Max_i [m] (NaN without any).
    blowups : int
        Scored instants with Max_i above the blow-up threshold.
    instants : int
        Scored instants (predictions that did not fail).
    failures : int
        Instants where the method failed.
    """

    rmse_m: float
    mae_m: float
    max_m: float
    blowups: int
    instants: int
    failures: int

    @property
    def metrics(self) -> tuple[float, float, float]:
        """(RMSE, MAE, Max) [m]."""
        return self.rmse_m, self.mae_m, self.max_m


def summarize(results: Sequence[InstantErrors], blowup_m: float) -> Summary:
    """Pool the instants of several runs and average their per-instant metrics.

    Parameters
    ----------
    results : sequence of InstantErrors
        Errors of one method on one or more runs.
    blowup_m : float
        Threshold on Max_i [m] of a blow-up.

    Returns
    -------
    Summary
        Means of RMSE_i, MAE_i, Max_i over the instants that did not fail.
    """
    errors = np.vstack([r.errors_m for r in results])
    errors = errors[np.all(np.isfinite(errors), axis=1)]
    failures = sum(r.failures for r in results)
    if errors.shape[0] == 0:
        return Summary(np.nan, np.nan, np.nan, 0, 0, failures)
    rmse, mae, worst = instant_metrics(errors)
    return Summary(float(rmse.mean()), float(mae.mean()), float(worst.mean()),
                   int(np.count_nonzero(worst > blowup_m)), int(errors.shape[0]), failures)


def mean_error_per_step(results: Sequence[InstantErrors]) -> NDArray[np.float64]:
    """Mean of e_mu over the non-failed instants of several runs: shape (N,) [m]."""
    errors = np.vstack([r.errors_m for r in results])
    errors = errors[np.all(np.isfinite(errors), axis=1)]
    return errors.mean(axis=0) if errors.shape[0] else np.full(errors.shape[1], np.nan)


@dataclass(frozen=True)
class RunResult:
    """Errors of every method of a run, keyed by method label."""

    run: Run
    errors: dict[str, InstantErrors]


def evaluate_run(run: Run, cfg: BenchConfig, history_len: int) -> RunResult:
    """Sample a run and evaluate every method on it at the run's prediction instants.

    Parameters
    ----------
    run : Run
        The run.
    cfg : BenchConfig
        Protocol constants.
    history_len : int
        History samples every method gets.

    Returns
    -------
    RunResult
        Per-method errors.
    """
    _, truth, measured = sample_run(run, cfg)
    instants = prediction_instants(cfg, history_len, truth.shape[0])
    errors = {spec.label: evaluate(measured, truth, instants[::spec.instant_stride], spec,
                                   steps=cfg.horizon_steps, ts_s=cfg.ts_s,
                                   history_len=history_len)
              for spec in run.methods}
    return RunResult(run, errors)


_THREAD_LIMITS: list[object] = []
"""Keeps the BLAS/OpenMP thread limit of this process alive."""


def limit_threads() -> None:
    """Limit BLAS and OpenMP to one thread in this process (after loading the GP's libraries)."""
    import sklearn.gaussian_process  # noqa: F401 - loads the BLAS/OpenMP the GP uses first
    _THREAD_LIMITS.append(threadpool_limits(limits=1))


def evaluate_runs(runs: Sequence[Run], cfg: BenchConfig, history_len: int,
                  log: Callable[[str], None]) -> list[RunResult]:
    """Evaluate every run, in ``cfg.workers`` processes; results in the order of ``runs``."""
    started = time.perf_counter()
    results: list[RunResult] = []
    parallel = cfg.workers > 1
    executor = (concurrent.futures.ProcessPoolExecutor(max_workers=cfg.workers,
                                                       initializer=limit_threads)
                if parallel else contextlib.nullcontext())
    with executor as pool:
        mapper = pool.map if parallel else map
        for result in mapper(evaluate_run, runs, repeat(cfg), repeat(history_len)):
            results.append(result)
            log(f'[{len(results)}/{len(runs)}] {result.run.name} '
                f'({time.perf_counter() - started:.0f} s)')
    return results


def group(results: Sequence[RunResult], label: str, *, family: str | None = None,
          noise_std_m: float | None = None) -> list[InstantErrors]:
    """Errors of method ``label`` on the runs of a family and/or noise level that have it."""
    return [r.errors[label] for r in results
            if label in r.errors
            and (family is None or r.run.family == family)
            and (noise_std_m is None or r.run.noise_std_m == noise_std_m)]


# ----------------------------------------------------------------------------------------------
# Timing (Table II)


@dataclass(frozen=True)
class Timing:
    """Timing of one method.

    Attributes
    ----------
    round_medians_ms : tuple of float
        Median call time of each completed round [ms].
    calls : int
        Timed calls in all rounds.
    failure : str
        Error message if a call raised (the method is then not timed any further), else ''.
    """

    round_medians_ms: tuple[float, ...]
    calls: int
    failure: str = ''

    @property
    def median_ms(self) -> float:
        """Median of the round medians [ms] (NaN if no round completed)."""
        if not self.round_medians_ms:
            return math.nan
        return float(np.median(self.round_medians_ms))


def timing_calls(history: NDArray[np.float64], cfg: BenchConfig
                 ) -> dict[str, tuple[str, Callable[[], object]]]:
    """The calls of Table II, each a fit + rollout of ``cfg.horizon_steps`` for one obstacle.

    Parameters
    ----------
    history : ndarray, shape (L, 3)
        Measured positions [m] every ``cfg.ts_s``, oldest first.
    cfg : BenchConfig
        Protocol constants.

    Returns
    -------
    dict of str to (str, callable)
        Label to the code shown in the report and a zero-argument call.
    """
    steps, ts_s = cfg.horizon_steps, cfg.ts_s
    window_s = gp_window_s(ts_s)

    @functools.cache
    def fed_predictor() -> KoopmanPredictor:
        """The predictor after update(t, p) with the whole history (built on the first call)."""
        predictor = KoopmanPredictor(config=KoopmanConfig(ts=ts_s))
        for index, position in enumerate(history):
            predictor.update(index * ts_s, position)
        return predictor

    def streaming() -> object:
        predictor = fed_predictor()
        predictor.refit()
        return predictor.predict(steps)

    selected = select_config(history, KoopmanConfig(ts=ts_s)).config
    fixed_options = {'delay_lags': selected.delay_lags, 'savgol_window': selected.savgol_window,
                     'history_vectors': selected.history_vectors, **NO_SELECTION}
    return {
        FIXED: (f'forecast(history, {steps}, **selected candidate, no selection)',
                lambda: forecast(history, steps, ts=ts_s, **fixed_options)),
        STREAMING: (f'refit(); predict({steps}) between two selections', streaming),
        SELECTION: ('select_config(history, KoopmanConfig())',
                    lambda: select_config(history, KoopmanConfig(ts=ts_s))),
        KOOPMAN_DEFAULT: (f'forecast(history, {steps}) (selects on every call)',
                          lambda: forecast(history, steps, ts=ts_s)),
        KOOPMAN_PAPER: (f'forecast(history, {steps}, preset="paper")',
                        lambda: forecast(history, steps, ts=ts_s, preset='paper')),
        CV: (f'forecast(history, {steps}, method="constant_velocity")',
             lambda: forecast(history, steps, ts=ts_s, method='constant_velocity')),
        GP: (f'forecast(history, {steps}, method="gp", window_s={_fmt(window_s or math.nan)})',
             lambda: forecast(history, steps, ts=ts_s, method='gp', window_s=window_s)),
    }


def time_methods(calls: Mapping[str, Callable[[], object]], cfg: BenchConfig,
                 slow_labels: Sequence[str] = ()) -> dict[str, Timing]:
    """Time calls in interleaved rounds with ``time.perf_counter_ns``, after a warm-up.

    Parameters
    ----------
    calls : mapping of str to callable
        Label to a zero-argument call.
    cfg : BenchConfig
        Rounds, repetitions and warm-up counts.
    slow_labels : sequence of str
        Labels timed with ``cfg.timing_gp_reps`` calls per round (and a single warm-up call).

    Returns
    -------
    dict of str to Timing
        Per-label round medians; a call that raises is reported and not timed any further.
    """
    medians: dict[str, list[float]] = {label: [] for label in calls}
    failures: dict[str, str] = {}
    reps = {label: cfg.timing_gp_reps if label in slow_labels else cfg.timing_reps
            for label in calls}
    for _ in range(cfg.timing_rounds):
        for label, call in calls.items():
            if label in failures:
                continue
            warmup = 1 if label in slow_labels else cfg.timing_warmup
            try:
                durations_ns = _call_durations_ns(call, warmup, reps[label])
            except Exception as error:  # noqa: BLE001 - reported in Table II
                failures[label] = f'{type(error).__name__}: {error}'
                continue
            medians[label].append(float(np.median(durations_ns)) / 1e6)
    return {label: Timing(tuple(values), reps[label] * len(values), failures.get(label, ''))
            for label, values in medians.items()}


def _call_durations_ns(call: Callable[[], object], warmup: int, reps: int) -> list[int]:
    """Durations [ns] of ``reps`` calls, each timed alone, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        call()
    durations_ns = []
    for _ in range(reps):
        start = time.perf_counter_ns()
        call()
        durations_ns.append(time.perf_counter_ns() - start)
    return durations_ns


@dataclass(frozen=True)
class TimingReport:
    """Table II: what was timed and the timings.

    Attributes
    ----------
    description : str
        The history the calls were timed on.
    codes : dict of str to str
        Label to the code of the timed call.
    timings : dict of str to Timing
        Label to its timing.
    """

    description: str
    codes: dict[str, str]
    timings: dict[str, Timing]

    def median_ms(self, label: str) -> float:
        """Median time [ms] of ``label`` (NaN if it was not timed)."""
        return self.timings[label].median_ms if label in self.timings else math.nan


def run_timing(cfg: BenchConfig, history_len: int) -> TimingReport:
    """Table II on one history (``history_len`` samples) of ``cfg.timing_trajectory``."""
    run = Run('timing', cfg.timing_trajectory, cfg.target_noise_m, ())
    _, _, measured = sample_run(run, cfg)
    end = min(cfg.timing_sample_index, measured.shape[0] - 1)
    history = measured[max(0, end + 1 - history_len):end + 1]
    calls = timing_calls(history, cfg)
    description = (f'{run.name}, history of {history.shape[0]} samples ending at '
                   f't = {end * cfg.ts_s:.1f} s (1-min load average of the machine when timing '
                   f'started: {os.getloadavg()[0]:.2f})')
    timings = time_methods({label: call for label, (_, call) in calls.items()}, cfg, [GP])
    return TimingReport(description, {label: code for label, (code, _) in calls.items()},
                        timings)


# ----------------------------------------------------------------------------------------------
# Report


def _fmt(value: float) -> str:
    """Three significant digits below 1000, whole numbers up to 1e5, else scientific."""
    if not np.isfinite(value):
        return 'n/a'
    if value == 0.0 or 1e-3 <= abs(value) < 1e3:
        return f'{value:.3g}'
    if 1e3 <= abs(value) < 1e5:
        return f'{value:.0f}'
    return f'{value:.2e}'


def _ratio(value: float) -> str:
    """A speed ratio such as '2327x'."""
    return f'{value:.0f}x' if np.isfinite(value) else 'n/a'


def _triple(summary: Summary) -> str:
    """'RMSE / MAE / Max' of a summary."""
    return ' / '.join(_fmt(v) for v in summary.metrics)


def _cell(summary: Summary) -> str:
    """Table I cell: metrics, blow-up count and failures."""
    text = f'{_triple(summary)} ({summary.blowups})'
    return text + (f', {summary.failures} failed' if summary.failures else '')


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """Markdown table lines."""
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    return lines + ['| ' + ' | '.join(row) + ' |' for row in rows]


def _family_label(family: str, count: int) -> str:
    """Family name with its run count."""
    return f'{family} ({count} run{"s" if count != 1 else ""})'


def render_protocol(cfg: BenchConfig, runs: Sequence[Run], history_len: int,
                    n_instants: int) -> list[str]:
    """Protocol section: trajectories, sampling, noise, instants, history, metrics."""
    families: dict[str, list[traj.Trajectory]] = {}
    for run in runs:
        members = families.setdefault(run.family, [])
        if run.trajectory not in members:
            members.append(run.trajectory)
    window_s = _fmt(koopman_window_s(cfg.ts_s))
    first_s = (history_len - 1) * cfg.ts_s
    lines = [
        '## Protocol',
        '',
        f'* Sampling Ts = {cfg.ts_s:g} s; each run lasts {cfg.duration_s:g} s '
        f'({int(round(cfg.duration_s / cfg.ts_s)) + 1} samples).',
        f'* Measurement noise: iid Gaussian per axis, sigma = '
        f'{", ".join(f"{s:g}" for s in cfg.noise_levels_m)} m; one realisation per (trajectory, '
        f'sigma), seeded from (seed {cfg.seed}, CRC32 of the run name).',
        f'* Prediction instants: every {cfg.instant_spacing_s:g} s from t = {first_s:.1f} s '
        f'(the first instant with a full history) to the end of the run minus the horizon: '
        f'{n_instants} instants per run, the same instants for every method'
        + (f', except that the GP (the slowest method, see Table II) predicts at one instant '
           f'in {cfg.gp_instant_stride} only; every comparison with the GP uses those common '
           f'instants'
           if cfg.gp_instant_stride > 1 else '') + '.',
        f'* History: at instant k every method gets the same last {history_len} raw samples '
        f'({(history_len - 1) * cfg.ts_s:.1f} s: the longest window any method uses plus '
        f'{cfg.history_margin_s:g} s). The default Koopman window is '
        f'KoopmanConfig().window_s = {window_s} s and the GP gets the same window '
        f'(option window_s).',
        f'* Horizon: N = {cfg.horizon_steps} steps ({cfg.horizon_steps * cfg.ts_s:g} s); the '
        f'prediction of step mu is compared with the noise-free position at k + mu.',
        '* Errors: e_mu = ||p_hat(k+mu) - p_true(k+mu)||_2 [m]; per instant i, '
        'RMSE_i = sqrt(mean_mu e_mu^2), MAE_i = mean_mu e_mu and Max_i = max_mu e_mu over '
        f'mu = 1..{cfg.horizon_steps}. Tables give the mean over instants (pooled over the runs '
        f'of a family, which all have the same number of instants) of RMSE_i, MAE_i and Max_i, '
        f'and the count of instants with Max_i > {cfg.blowup_m:g} m. A method that raises (or '
        'returns a non-finite array) at an instant is counted as a failure there and that '
        'instant is left out of its means.',
        '* Methods: Koopman (default) = forecast(method="koopman") with KoopmanConfig() '
        'defaults; Koopman (paper) = preset="paper" (the paper\'s literal pipeline); '
        f'GP = forecast(method="gp", window_s={window_s}) (Olcay et al. 2024 as in the '
        'paper: C*RBF+White per axis); constant velocity = forecast(method="constant_velocity").',
        '',
        'Trajectories (noise-free definitions in koopman_nav/bench/trajectories.py; lengths '
        'in m, speeds in m/s, figure-eight speeds are mean speeds over a period); the '
        'parameters shared by a family follow its list:',
        '',
    ]
    lines += [f'* {family}: {"; ".join(t.name for t in members)}. '
              f'{_shared_parameters(members)}' for family, members in families.items()]
    return lines


def _shared_parameters(trajectories: Sequence[traj.Trajectory]) -> str:
    """'field=value' of the dataclass fields equal across ``trajectories`` (except the name)."""
    first = trajectories[0]
    return ', '.join(f'{f.name}={getattr(first, f.name)}' for f in fields(first)
                     if f.name != 'name'
                     and all(getattr(t, f.name) == getattr(first, f.name) for t in trajectories))


def render_table_i(results: Sequence[RunResult], cfg: BenchConfig) -> list[str]:
    """Table I: the four methods on every family and noise level."""
    lines = ['## Table I: prediction error', '',
             f'Horizon {cfg.horizon_steps} steps ({cfg.horizon_steps * cfg.ts_s:g} s). Each cell '
             'is RMSE / MAE / Max [m], means over instants, and (in brackets) the count of '
             f'instants with Max_i > {cfg.blowup_m:g} m. The first two families are the '
             'paper\'s (circle and planar figure-eight of Gerono).', '']
    families = list(dict.fromkeys(r.run.family for r in results))
    for noise in cfg.noise_levels_m:
        rows = []
        for family in families:
            count = len(group(results, KOOPMAN_DEFAULT, family=family, noise_std_m=noise))
            rows.append([_family_label(family, count)] + [
                _cell(summarize(group(results, label, family=family, noise_std_m=noise),
                                cfg.blowup_m)) for label in MAIN_LABELS])
        lines += [f'**sigma = {noise:g} m**', '']
        lines += _table(['family'] + list(MAIN_LABELS), rows) + ['']
    lines += ['The paper\'s Table I (Gazebo, LiDAR noise 0.01 m; horizon and aggregation not '
              'stated), RMSE / MAE / MaxErr [m]:', '']
    lines += _table(['motion', 'GP (paper)', 'Koopman (paper)'],
                    [[family, ' / '.join(f'{v:.2f}' for v in values['GP']),
                      ' / '.join(f'{v:.2f}' for v in values['Koopman'])]
                     for family, values in PAPER_TABLE_I.items()])
    return lines + ['']


@dataclass(frozen=True)
class TargetRow:
    """One line of the targets table."""

    name: str
    measured: str
    target: str
    passed: bool


def _beats(a: Summary, b: Summary) -> bool:
    """True if ``a`` is strictly below ``b`` on RMSE, MAE and Max."""
    return all(x < y for x, y in zip(a.metrics, b.metrics))


def evaluate_targets(results: Sequence[RunResult], timing: TimingReport, cfg: BenchConfig
                     ) -> tuple[list[TargetRow], list[list[str]]]:
    """The issue's targets and the per-trajectory rows behind them.

    Returns
    -------
    rows : list of TargetRow
        Measured value, target and verdict.
    per_trajectory : list of list of str
        One table row per target trajectory.
    """
    target_runs = [r for r in results
                   if r.run.family in PAPER_FAMILIES and r.run.noise_std_m == cfg.target_noise_m]
    per_trajectory, beats_gp, beats_cv, blowups = [], 0, 0, 0
    for result in target_runs:
        koopman, gp_errors = result.errors[KOOPMAN_DEFAULT], result.errors[GP]
        own = summarize([koopman], cfg.blowup_m)
        common = summarize([koopman.restricted(gp_errors.instants)], cfg.blowup_m)
        gp = summarize([gp_errors], cfg.blowup_m)
        cv = summarize([result.errors[CV]], cfg.blowup_m)
        wins_gp, wins_cv = _beats(common, gp), _beats(own, cv)
        beats_gp += wins_gp
        beats_cv += wins_cv
        blowups += own.blowups + own.failures
        per_trajectory.append([result.run.trajectory.name, _triple(own), _triple(gp),
                               _triple(cv), str(own.blowups + own.failures),
                               'yes' if wins_gp else '**no**', 'yes' if wins_cv else '**no**'])
    rows = []
    for family, target in (('circle', cfg.circle_rmse_target_m),
                           ('gerono', cfg.figure8_rmse_target_m)):
        found = group(target_runs, KOOPMAN_DEFAULT, family=family)
        rmse = summarize(found, cfg.blowup_m).rmse_m
        rows.append(TargetRow(f'Koopman (default) RMSE, {_family_label(family, len(found))}',
                              f'{_fmt(rmse)} m', f'<= {target:g} m', bool(rmse <= target)))
    n = len(target_runs)
    rows += [
        TargetRow('Koopman (default) below the GP on RMSE, MAE and Max, per trajectory',
                  f'{beats_gp}/{n}', f'{n}/{n}', beats_gp == n),
        TargetRow('Koopman (default) below constant velocity on RMSE, MAE and Max, per '
                  'trajectory', f'{beats_cv}/{n}', f'{n}/{n}', beats_cv == n),
        TargetRow(f'Koopman (default) instants with an error > {cfg.blowup_m:g} m (or failed)',
                  str(blowups), '0', blowups == 0),
    ]
    fit_ms, streaming_ms = timing.median_ms(FIXED), timing.median_ms(STREAMING)
    per_refit_ms = amortized_refit_ms(timing)
    gp_ms = timing.median_ms(GP)
    rows += [
        TargetRow(f'Koopman (default) fit + rollout, one obstacle ({FIXED}; {STREAMING} '
                  f'refit() + predict(): {_fmt(streaming_ms)} ms; with the online selection '
                  f'amortized over its period: {_fmt(per_refit_ms)} ms per refit)',
                  f'{_fmt(fit_ms)} ms', f'<= {cfg.koopman_time_target_ms:g} ms',
                  bool(fit_ms <= cfg.koopman_time_target_ms)),
        TargetRow(f'GP / Koopman (default) fit + rollout time, same run (GP / amortized '
                  f'refit: {_ratio(gp_ms / per_refit_ms)})',
                  _ratio(gp_ms / fit_ms), f'>= {cfg.gp_speedup_target:g}x',
                  bool(gp_ms / fit_ms >= cfg.gp_speedup_target)),
    ]
    return rows, per_trajectory


def amortized_refit_ms(timing: TimingReport) -> float:
    """Mean time [ms] of one refit + predict in the node: the selection runs every
    selection_period_s, i.e. once every selection_period_s / koopman_period_s refits."""
    config = KoopmanConfig()
    refits_per_selection = config.selection_period_s / config.koopman_period_s
    return timing.median_ms(STREAMING) + timing.median_ms(SELECTION) / refits_per_selection


def render_targets(results: Sequence[RunResult], timing: TimingReport,
                   cfg: BenchConfig) -> list[str]:
    """Targets table (PASS/MISS) and its per-trajectory rows."""
    rows, per_trajectory = evaluate_targets(results, timing, cfg)
    lines = ['## Targets', '',
             f'sigma = {cfg.target_noise_m:g} m, horizon {cfg.horizon_steps} steps '
             f'({cfg.horizon_steps * cfg.ts_s:g} s), circles and Gerono figure-eights of the grid '
             f'above, judged on {KOOPMAN_DEFAULT} (forecast(), which also selects its '
             f'configuration at every call; {STREAMING} in Table I is the same predictor run as '
             'the MPC node runs it). The timing rows come from Table II: fit + rollout is what '
             'the node does at every refit (every T_kappa = 1 s); the online selection runs '
             'every selection_period_s and is given apart, and amortized.', '']
    lines += _table(['target', 'measured', 'target value', 'verdict'],
                    [[r.name, r.measured, r.target, 'PASS' if r.passed else '**MISS**']
                     for r in rows])
    lines += ['', 'Per trajectory (RMSE / MAE / Max [m]; "beats GP" compares on the instants '
              'the GP predicted at):', '']
    lines += _table(['trajectory', 'Koopman (default)', 'GP', 'constant velocity',
                     f'> {cfg.blowup_m:g} m or failed', 'beats GP', 'beats CV'], per_trajectory)
    return lines + ['']


def render_table_ii(timing: TimingReport, cfg: BenchConfig) -> list[str]:
    """Table II: median time per prediction and ratios to the GP."""
    gp_ms = timing.median_ms(GP)
    rows = []
    for label, measured in timing.timings.items():
        spread = (f'{_fmt(min(measured.round_medians_ms))} - '
                  f'{_fmt(max(measured.round_medians_ms))}' if measured.round_medians_ms
                  else 'n/a')
        rows.append([label, f'`{timing.codes[label]}`', _fmt(measured.median_ms), spread,
                     str(measured.calls), _ratio(gp_ms / measured.median_ms),
                     measured.failure.replace('|', '/') or '-'])
    lines = ['## Table II: time per prediction', '',
             f'One obstacle, fit + rollout of {cfg.horizon_steps} steps on {timing.description}. '
             f'{cfg.timing_rounds} interleaved rounds in this process (every method once per '
             'round, after an untimed warm-up), BLAS/OpenMP on 1 thread, '
             'time.perf_counter_ns around each call; the median is the median of the round '
             'medians.', '']
    lines += _table(['method', 'call', 'median [ms]', 'range of round medians [ms]',
                     'timed calls', 'GP / this', 'failure'], rows)
    lines += ['', f'The paper\'s Table II: Koopman {PAPER_TABLE_II_MS["Koopman"]:g} ms, GP '
              f'{PAPER_TABLE_II_MS["GP"]:g} ms (ratio '
              f'{PAPER_TABLE_II_MS["GP"] / PAPER_TABLE_II_MS["Koopman"]:.0f}x), on an AMD Ryzen 9 '
              '3900X.', '']
    return lines


def render_figure_tables(results: Sequence[RunResult], cfg: BenchConfig) -> list[str]:
    """The numbers behind Figs. 4 and 5 (mean RMSE over instants, paper noise)."""
    noise = cfg.paper_noise_m
    lines = ['## Figures', '',
             f'Both figures use the circle and Gerono runs at sigma = {noise:g} m.', '',
             '![Fig. 4](fig4_lifting.png)', '',
             'Fig. 4 data: RMSE / MAE / Max [m] (instants > 5 m) per lifting function:', '']
    rows = []
    for preset in PRESET_STYLES:
        for lift in cfg.liftings:
            label = lifting_label(preset, lift)
            rows.append([label] + [_cell(summarize(group(results, label, family=family,
                                                         noise_std_m=noise), cfg.blowup_m))
                                   for family in PAPER_FAMILIES])
    lines += _table(['setting'] + list(PAPER_FAMILIES), rows)
    lines += ['', '![Fig. 5](fig5_step_and_history.png)', '',
              'Fig. 5 data: RMSE / MAE / Max [m] (instants > 5 m) per history length O '
              '(Koopman option history_vectors):', '']
    rows = []
    for preset in PRESET_STYLES:
        for count in cfg.history_vectors_sweep:
            label = history_label(preset, count)
            window_s = koopman_window_s(cfg.ts_s, preset=preset, history_vectors=count)
            rows.append([f'{label} ({_fmt(window_s)} s)'] + [
                _cell(summarize(group(results, label, family=family, noise_std_m=noise),
                                cfg.blowup_m)) for family in PAPER_FAMILIES])
    lines += _table(['setting (window)'] + list(PAPER_FAMILIES), rows)
    return lines + ['']


def render_failures(results: Sequence[RunResult]) -> list[str]:
    """Methods that raised or returned a non-finite array, with counts and a first message."""
    counts: dict[str, int] = {}
    first: dict[str, str] = {}
    for result in results:
        for label, errors in result.errors.items():
            if errors.failures:
                counts[label] = counts.get(label, 0) + errors.failures
                first.setdefault(label, f'{result.run.name}, {errors.first_failure}')
    lines = ['## Failures', '']
    if not counts:
        return lines + ['No method raised or returned a non-finite prediction.', '']
    lines += _table(['method', 'failed instants', 'first failure'],
                    [[label, str(counts[label]), first[label].replace('|', '/')]
                     for label in counts])
    return lines + ['']


def render_setup(mode: str, wall_s: float, cfg: BenchConfig) -> list[str]:
    """Header: mode, software versions, machine, wall time."""
    versions = ', '.join(f'{name} {importlib.metadata.version(name)}'
                         for name in ('numpy', 'scipy', 'scikit-learn', 'matplotlib'))
    return ['# Prediction benchmark', '',
            f'Mode: {mode}. Python {platform.python_version()}, {versions}; '
            f'{os.cpu_count()} CPUs ({platform.machine()}); accuracy runs in {cfg.workers} '
            f'process(es); wall time {wall_s:.0f} s. Produced by '
            '`python -m koopman_nav.bench.prediction`.', '']


def render_report(mode: str, wall_s: float, cfg: BenchConfig, runs: Sequence[Run],
                  history_len: int, results: Sequence[RunResult],
                  timing: TimingReport) -> str:
    """The whole report as markdown.

    Parameters
    ----------
    mode : str
        'quick' or 'full'.
    wall_s : float
        Wall time of the benchmark so far [s].
    cfg : BenchConfig
        Protocol constants.
    runs : sequence of Run
        Every run.
    history_len : int
        History samples every method got.
    results : sequence of RunResult
        Per-run errors, in the order of ``runs``.
    timing : TimingReport
        Table II.

    Returns
    -------
    str
        Markdown.
    """
    n_instants = int(results[0].errors[KOOPMAN_DEFAULT].instants.size)
    lines = render_setup(mode, wall_s, cfg)
    lines += render_protocol(cfg, runs, history_len, n_instants) + ['']
    lines += render_table_i(results, cfg)
    lines += render_targets(results, timing, cfg)
    lines += render_table_ii(timing, cfg)
    lines += render_figure_tables(results, cfg)
    lines += render_failures(results)
    return '\n'.join(lines)


# ----------------------------------------------------------------------------------------------
# Figures


def path_snapshot(results: Sequence[RunResult], cfg: BenchConfig, history_len: int
                  ) -> tuple[str, NDArray[np.float64], NDArray[np.float64],
                             dict[str, NDArray[np.float64]]]:
    """Predictions of the Fig. 4 settings at the middle instant of the first Gerono run.

    Returns
    -------
    name : str
        Run name and time of the instant.
    past, future : ndarray, shapes (L, 3) and (N, 3)
        Measured history (its last ``cfg.path_history_s``) and noise-free future [m].
    predictions : dict of str to ndarray, shape (N, 3)
        Label to predicted positions [m] (settings that raise are left out).
    """
    run = next(r.run for r in results
               if r.run.family == 'gerono' and r.run.noise_std_m == cfg.paper_noise_m)
    _, truth, measured = sample_run(run, cfg)
    instants = prediction_instants(cfg, history_len, truth.shape[0])
    k = int(instants[instants.size // 2])
    past = measured[k + 1 - history_len:k + 1]
    shown = int(round(cfg.path_history_s / cfg.ts_s)) + 1
    predictions = {}
    for spec in lifting_methods(cfg):
        try:
            predictions[spec.label] = forecast(past, cfg.horizon_steps, ts=cfg.ts_s,
                                               method=spec.method, **spec.options)
        except Exception:  # noqa: BLE001 - a failing setting is simply not drawn
            continue
    name = f'{run.name}, t = {k * cfg.ts_s:.1f} s'
    return name, past[-shown:], truth[k + 1:k + 1 + cfg.horizon_steps], predictions


def _step_axis(axes: Axes, cfg: BenchConfig, title: str) -> None:
    """Labels, log scale and grid of an error-vs-step panel."""
    axes.set_xlabel('prediction step mu')
    axes.set_ylabel('mean error e_mu [m]')
    axes.set_yscale('log')
    axes.set_title(title, fontsize=10)
    axes.grid(True, which='both', alpha=0.3)
    axes.set_xlim(1, cfg.horizon_steps)


def plot_fig4(results: Sequence[RunResult], cfg: BenchConfig, history_len: int,
              path: Path) -> None:
    """Fig. 4: error vs step for the lifts p, pv, pva (both presets), and one predicted path.

    Parameters
    ----------
    results : sequence of RunResult
        Accuracy runs; the circle and Gerono runs at ``cfg.paper_noise_m`` are drawn.
    cfg : BenchConfig
        Protocol constants.
    history_len : int
        History samples the methods get (for the path plot).
    path : pathlib.Path
        PNG file to write.
    """
    figure = Figure(figsize=(15, 4.6), layout='constrained')
    axes = figure.subplots(1, 3)
    steps = np.arange(1, cfg.horizon_steps + 1)
    for ax, family in zip(axes[:2], PAPER_FAMILIES):
        for preset, style in PRESET_STYLES.items():
            for color, lift in enumerate(cfg.liftings):
                label = lifting_label(preset, lift)
                found = group(results, label, family=family, noise_std_m=cfg.paper_noise_m)
                ax.plot(steps, mean_error_per_step(found), style, color=f'C{color}',
                        marker='.', label=label)
        _step_axis(ax, cfg, f'{family}, sigma = {cfg.paper_noise_m:g} m')
        ax.legend(fontsize=7)
    name, past, future, predictions = path_snapshot(results, cfg, history_len)
    ax = axes[2]
    ax.plot(past[:, 0], past[:, 1], '.', color='0.6', markersize=3, label='measured history')
    ax.plot(future[:, 0], future[:, 1], 'k-', linewidth=2.5, label='true future')
    for preset, style in PRESET_STYLES.items():
        for color, lift in enumerate(cfg.liftings):
            label = lifting_label(preset, lift)
            if label in predictions:
                ax.plot(predictions[label][:, 0], predictions[label][:, 1], style,
                        color=f'C{color}', marker='.', markersize=4, label=label)
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(name, fontsize=10)
    ax.legend(fontsize=7)
    figure.suptitle('Fig. 4: lifting functions psi_p, psi_pv, psi_pva')
    figure.savefig(path, dpi=110)


def plot_fig5(results: Sequence[RunResult], cfg: BenchConfig, path: Path) -> None:
    """Fig. 5: error vs prediction step per method, and error vs history length O.

    Parameters
    ----------
    results : sequence of RunResult
        Accuracy runs; the circle and Gerono runs at ``cfg.paper_noise_m`` are drawn.
    cfg : BenchConfig
        Protocol constants.
    path : pathlib.Path
        PNG file to write.
    """
    figure = Figure(figsize=(15, 4.6), layout='constrained')
    axes = figure.subplots(1, 3)
    steps = np.arange(1, cfg.horizon_steps + 1)
    noise = cfg.paper_noise_m
    for ax, family in zip(axes[:2], PAPER_FAMILIES):
        for label in MAIN_LABELS:
            ax.plot(steps, mean_error_per_step(group(results, label, family=family,
                                                     noise_std_m=noise)),
                    marker='.', label=label)
        _step_axis(ax, cfg, f'{family}, sigma = {noise:g} m')
        ax.legend(fontsize=8)
    ax = axes[2]
    counts = np.asarray(cfg.history_vectors_sweep)
    for preset, style in PRESET_STYLES.items():
        for color, family in enumerate(PAPER_FAMILIES):
            rmse = [summarize(group(results, history_label(preset, count), family=family,
                                    noise_std_m=noise), cfg.blowup_m).rmse_m
                    for count in counts]
            ax.plot(counts, rmse, style, color=f'C{color}', marker='o',
                    label=f'{preset}, {family}')
    ax.set_xlabel('history length O (history_vectors, 1 s apart)')
    ax.set_ylabel(f'mean RMSE over {cfg.horizon_steps} steps [m]')
    ax.set_yscale('log')
    ax.set_xticks(counts)
    ax.grid(True, which='both', alpha=0.3)
    ax.set_title(f'history length, sigma = {noise:g} m', fontsize=10)
    ax.legend(fontsize=8)
    figure.suptitle('Fig. 5: prediction step and history length')
    figure.savefig(path, dpi=110)


# ----------------------------------------------------------------------------------------------
# Entry point


def run_bench(cfg: BenchConfig, out_dir: Path, mode: str,
              log: Callable[[str], None] = lambda message: None) -> str:
    """Run the whole benchmark, write the report and figures to ``out_dir``, return the report.

    Parameters
    ----------
    cfg : BenchConfig
        Protocol constants.
    out_dir : pathlib.Path
        Output directory (created if needed).
    mode : str
        Name of the mode, for the report header.
    log : callable, optional
        Receives progress messages.

    Returns
    -------
    str
        The report (markdown).
    """
    started = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = build_runs(cfg)
    history_len = history_samples(cfg, runs)
    results = evaluate_runs(runs, cfg, history_len, log)
    log('timing (Table II)')
    timing = run_timing(cfg, history_len)
    log('figures')
    plot_fig4(results, cfg, history_len, out_dir / 'fig4_lifting.png')
    plot_fig5(results, cfg, out_dir / 'fig5_step_and_history.png')
    report = render_report(mode, time.perf_counter() - started, cfg, runs, history_len,
                           results, timing)
    (out_dir / 'report.md').write_text(report + '\n', encoding='utf-8')
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m koopman_nav.bench.prediction [--quick] [--out DIR]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help='reduced grid, fewer instants and timing repetitions (< 1 min)')
    parser.add_argument('--out', type=Path, default=Path('results/prediction'),
                        help='output directory (default: results/prediction)')
    parser.add_argument('--workers', type=int, default=None,
                        help='worker processes for the accuracy runs (default: 2)')
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    if args.workers is not None:
        cfg = replace(cfg, workers=max(1, args.workers))
    limit_threads()
    report = run_bench(cfg, args.out, 'quick' if args.quick else 'full',
                       log=lambda message: print(message, file=sys.stderr, flush=True))
    print(report)
    return 0


if __name__ == '__main__':
    sys.exit(main())
