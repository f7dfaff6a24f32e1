"""
Real-data benchmark: recorded drones and people as obstacles, against the simplest baselines.

``python -m koopman_nav.bench.prediction --real DIR`` reads the CSVs of DIR (EuRoC, UZH-FPV,
ETH/UCY; see the folder's README), and at origins every ``origin_spacing`` samples of every
track scores, on the same histories in the same process:

- ``forecast()`` (the default Koopman predictor with its online mixture; single shot);
- the streaming :class:`KoopmanPredictor`, fed every sample from the track's start as the MPC
  node feeds it (update each sample, refit every T_kappa, a prediction every period);
- constant velocity (``forecast(method='constant_velocity')``) and constant position (the
  newest sample);
- the paper-style GP (three per-axis fits re-optimised from a fixed start at every call) and a
  fair GP (one multi-output fit warm-started from the track's previous fit), on every
  ``gp_origin_stride``-th origin.

Histories are the newest ``max_history`` samples with iid Gaussian noise; errors are against the
recorded (noise-free) positions; each window's RMSE is over the horizon, and tables give their
means. Coverage is the share of (window, step) pairs whose true position lies within the radius.
Timing is of the scored calls themselves, in CPU time of the calling thread (BLAS on one thread;
the machine is shared, and wall time would count the other processes): forecast() per call, the
streaming predictor as its total over all periods divided by the periods (per obstacle,
amortized: update, refit every T_kappa, forecast every period), the GPs per call. The streaming
total is also kept over the periods from a track's first origin to its last (``matched_*``):
the GPs are timed only on origins of that range, so that share of the periods has the GP
windows' history lengths, and the GP / streaming ratio compares the two on it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import csv
from dataclasses import dataclass, field
import math
from pathlib import Path
import time
import zlib

from koopman_nav.prediction import forecast, koopman_forecast, KoopmanConfig, KoopmanPredictor
from koopman_nav.prediction.gaussian_process import gp_forecast, WarmStartGP
import numpy as np
from numpy.typing import NDArray

GROUPS = {'euroc': 'EuRoC', 'uzh_fpv': 'UZH-FPV', 'eth_ucy': 'ETH/UCY'}
"""Sub-folder of the data directory to group name."""
PEOPLE = 'eth_ucy'
RACING = 'uzh_fpv'

KOOPMAN = 'forecast()'
STREAMING = 'KoopmanPredictor'
CV = 'constant velocity'
CP = 'constant position'
GP_PAPER = 'GP (paper)'
GP_FAIR = 'GP (fair)'
METHODS = (KOOPMAN, STREAMING, CV, CP, GP_PAPER, GP_FAIR)


@dataclass(frozen=True)
class RealConfig:
    """
    Every constant of the real-data protocol (the issue's).

    Attributes
    ----------
    ts_s: sample period of the data and of the predictions [s].
    horizon_steps: predicted steps (3 s).
    max_history: newest samples a single-shot method gets.
    min_history_people, min_history_drones: fewest samples of history at an origin.
    noise_std_m: iid Gaussian noise per axis added to the history [m].
    origin_spacing: samples between origins.
    gp_origin_stride: the GPs predict at every n-th origin of a track (they are slow).
    gp_window_s: window of both GPs [s] (the default Koopman window).
    tolerance: the default may be this much worse than the better baseline (2 %).
    racing_gain: on the racing laps, at least this far below constant velocity (40 %).
    coverage_tolerance: coverage within this of the target (5 points).
    streaming_target_ms: amortized cost per obstacle and control period [ms].
    gp_speedup_target: the fair GP at least this many times slower.
    seed: base of the per-track noise seeds.
    options: Koopman options of both Koopman methods (ablation rows change them).

    """

    ts_s: float = 0.2
    horizon_steps: int = 15
    max_history: int = 150
    min_history_people: int = 20
    min_history_drones: int = 50
    noise_std_m: float = 0.02
    origin_spacing: int = 5
    gp_origin_stride: int = 4
    gp_window_s: float = KoopmanConfig().window_s
    tolerance: float = 0.02
    racing_gain: float = 0.40
    coverage_tolerance: float = 0.05
    streaming_target_ms: float = 0.2
    gp_speedup_target: float = 50.0
    seed: int = 13
    options: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class Sequence_:
    """One recorded sequence: its group folder, name and tracks ((N, 3) positions each)."""

    group: str
    name: str
    tracks: tuple[NDArray[np.float64], ...]


def load_sequences(directory: Path, ts_s: float) -> list[Sequence_]:
    """Every sequence under ``directory``; pedestrian files at ``ts_s`` (``*_ts0.2.csv``)."""
    sequences = []
    for folder in GROUPS:
        for path in sorted((directory / folder).glob('*.csv')):
            with path.open(newline='') as handle:
                rows = list(csv.DictReader(handle))
            if 'track' in rows[0]:
                if not path.stem.endswith(f'_ts{ts_s:g}'):
                    continue
                tracks: dict[str, list] = {}
                for row in rows:
                    tracks.setdefault(row['track'], []).append(
                        [float(row['x']), float(row['y']), float(row['z'])])
                arrays = tuple(np.array(track) for track in tracks.values())
                name = path.stem.removesuffix(f'_ts{ts_s:g}')
            else:
                arrays = (np.array([[float(row['x']), float(row['y']), float(row['z'])]
                                    for row in rows]),)
                name = path.stem
            sequences.append(Sequence_(folder, name, arrays))
    return sequences


def origins(length: int, min_history: int, cfg: RealConfig) -> range:
    """Origins k (newest sample index) with enough history and a whole horizon after them."""
    return range(min_history - 1, length - cfg.horizon_steps, cfg.origin_spacing)


@dataclass
class TrackResult:
    """Per-window RMSE [m] per method, coverage hits, and the time of the scored calls."""

    rmse: dict[str, list[float]] = field(default_factory=dict)
    inside: dict[str, list[NDArray[np.bool_]]] = field(default_factory=dict)
    call_ns: dict[str, list[int]] = field(default_factory=dict)
    gp_mask: list[bool] = field(default_factory=list)
    streaming_ns: int = 0
    streaming_periods: int = 0
    matched_ns: int = 0
    matched_periods: int = 0


def _score(result: TrackResult, label: str, predicted: NDArray[np.float64],
           truth: NDArray[np.float64], radius: NDArray[np.float64] | None = None) -> None:
    errors = np.linalg.norm(predicted - truth, axis=1)
    result.rmse.setdefault(label, []).append(float(np.sqrt(np.mean(errors ** 2))))
    if radius is not None:
        result.inside.setdefault(label, []).append(errors <= radius)


def evaluate_track(truth: NDArray[np.float64], measured: NDArray[np.float64], min_history: int,
                   cfg: RealConfig, methods: Sequence[str] = METHODS) -> TrackResult:
    """Score ``methods`` at every origin of one track (histories from ``measured``)."""
    result = TrackResult()
    steps, ts = cfg.horizon_steps, cfg.ts_s
    config = KoopmanConfig.from_options(ts=ts, **cfg.options)
    scored = origins(truth.shape[0], min_history, cfg)
    gp_origins = set(scored[::cfg.gp_origin_stride])
    streamed = _stream(measured, scored, cfg, config, result) if STREAMING in methods else {}
    fair = WarmStartGP(window_s=cfg.gp_window_s)
    for k in scored:
        history = measured[max(0, k + 1 - cfg.max_history):k + 1]
        future = truth[k + 1:k + 1 + steps]
        result.gp_mask.append(k in gp_origins)
        if STREAMING in methods:
            _score(result, STREAMING, streamed[k].positions, future, streamed[k].radius)
        calls: dict[str, Callable[[], object]] = {}
        if KOOPMAN in methods:  # forecast(history, steps) with its radius: the same call
            calls[KOOPMAN] = lambda: koopman_forecast(history, steps, config)
        if CV in methods:
            calls[CV] = lambda: forecast(history, steps, ts=ts, method='constant_velocity')
        if CP in methods:
            calls[CP] = lambda: np.repeat(history[-1:], steps, axis=0)
        if k in gp_origins and GP_PAPER in methods:
            calls[GP_PAPER] = lambda: gp_forecast(history, steps, ts, window_s=cfg.gp_window_s)
        if k in gp_origins and GP_FAIR in methods:
            calls[GP_FAIR] = lambda: fair.forecast(history, steps, ts)
        for label, call in calls.items():
            started = time.thread_time_ns()
            output = call()
            result.call_ns.setdefault(label, []).append(time.thread_time_ns() - started)
            if label == KOOPMAN:
                _score(result, label, output.positions, future, output.radius)
            else:
                _score(result, label, output, future)
    return result


def _stream(measured: NDArray[np.float64], scored: range, cfg: RealConfig,
            config: KoopmanConfig, result: TrackResult) -> dict:
    """Feed the track sample by sample as the node does; the forecasts at the scored origins."""
    predictor = KoopmanPredictor(config)
    wanted, out = set(scored), {}
    last_refit = -math.inf
    last = max(scored) if len(scored) else -1
    first = min(scored) if len(scored) else 0
    started = matched = time.thread_time_ns()
    for k in range(last + 1):
        if k == first:
            matched = time.thread_time_ns()
        t = k * cfg.ts_s
        predictor.update(t, measured[k])
        if t - last_refit >= config.koopman_period_s - 1e-9:
            predictor.refit()
            last_refit = t
        prediction = predictor.forecast(cfg.horizon_steps)
        if k in wanted:
            out[k] = prediction
    ended = time.thread_time_ns()
    result.streaming_ns += ended - started
    result.streaming_periods += last + 1
    result.matched_ns += ended - matched
    result.matched_periods += last + 1 - first if last >= first else 0
    return out


def noisy(track: NDArray[np.float64], key: str, cfg: RealConfig) -> NDArray[np.float64]:
    """Add the protocol's iid noise to the track, seeded by the track's name."""
    rng = np.random.default_rng([cfg.seed, zlib.crc32(key.encode())])
    return track + rng.normal(0.0, cfg.noise_std_m, track.shape)


@dataclass
class SequenceResult:
    """The merged results of a sequence's tracks."""

    group: str
    name: str
    tracks: int
    result: TrackResult


def evaluate_sequences(sequences: Sequence[Sequence_], cfg: RealConfig,
                       methods: Sequence[str] = METHODS, track_stride: int = 1,
                       log: Callable[[str], None] = lambda message: None
                       ) -> list[SequenceResult]:
    """Every (``track_stride``-th) track of every sequence, merged per sequence."""
    results = []
    for sequence in sequences:
        merged = TrackResult()
        minimum = cfg.min_history_people if sequence.group == PEOPLE else cfg.min_history_drones
        count = 0
        for index, track in enumerate(sequence.tracks[::track_stride]):
            if track.shape[0] < minimum + cfg.horizon_steps:
                continue
            count += 1
            part = evaluate_track(track, noisy(track, f'{sequence.name}/{index}', cfg),
                                  minimum, cfg, methods)
            for name in ('rmse', 'inside', 'call_ns'):
                for label, values in getattr(part, name).items():
                    getattr(merged, name).setdefault(label, []).extend(values)
            merged.gp_mask.extend(part.gp_mask)
            for name in ('streaming_ns', 'streaming_periods', 'matched_ns', 'matched_periods'):
                setattr(merged, name, getattr(merged, name) + getattr(part, name))
        results.append(SequenceResult(sequence.group, sequence.name, count, merged))
        log(f'{sequence.group}/{sequence.name}: {count} tracks')
    return results
