"""Protocol of the synthetic prediction benchmark: constants, trajectories, methods, runs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
import math
import zlib

from koopman_nav.bench import trajectories as traj
from koopman_nav.prediction import KoopmanConfig
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class BenchConfig:
    """
    Every constant of the benchmark protocol (see :data:`FULL` and :data:`QUICK`).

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
        Target on the streaming predictor's amortized time per obstacle and control period [ms].
    gp_speedup_target : float
        Target on the ratio of the fair GP to that time.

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
    koopman_time_target_ms: float = 0.2
    gp_speedup_target: float = 50.0

    @property
    def instant_stride(self) -> int:
        """Return the samples between two prediction instants."""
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
PERIODS = 'KoopmanPredictor, one control period (amortized)'
GP_FAIR = 'GP (fair: one multi-output fit, warm-started)'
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
    """
    Return the benchmark's trajectories by family.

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
    """
    One predictor setting: a ``forecast`` method with its options.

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
    """
    ``KoopmanConfig(ts=ts_s, **options).window_s`` [s], or NaN if the options are rejected.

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
    """Return the methods of Table I; the GP gets the default Koopman window."""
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
    """
    One sampled trajectory and the methods evaluated on it.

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
        """Return the unique run name, also the source of its noise seed."""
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
    """Return the history samples every method gets: the longest window plus the margin."""
    longest_s = max(method_window_s(spec, cfg.ts_s) for run in runs for spec in run.methods)
    return int(round((longest_s + cfg.history_margin_s) / cfg.ts_s)) + 1


def prediction_instants(cfg: BenchConfig, history_len: int, n_samples: int) -> NDArray[np.int_]:
    """
    Sample indices k of the prediction instants of a run of ``n_samples`` samples.

    The first instant has a full history (``history_len`` samples up to k); they are
    ``instant_stride`` samples apart, and the last leaves room for the horizon.
    """
    return np.arange(history_len - 1, n_samples - cfg.horizon_steps, cfg.instant_stride)


def sample_run(run: Run, cfg: BenchConfig
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Sample a run with its own seeded noise: (t [s] (M,), truth [m] (M, 3), measured (M, 3))."""
    rng = np.random.default_rng([cfg.seed, zlib.crc32(run.name.encode())])
    return traj.sample(run.trajectory, cfg.duration_s, cfg.ts_s, run.noise_std_m, rng)
