"""Timing of the synthetic benchmark (Table II): the calls, interleaved rounds, medians."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
import functools
import math
import os
import time

from koopman_nav.bench.prediction.protocol import (BenchConfig, CV, GP, GP_FAIR, gp_window_s,
                                                   KOOPMAN_DEFAULT, KOOPMAN_PAPER, PERIODS, Run,
                                                   sample_run)
from koopman_nav.prediction import forecast, KoopmanConfig, KoopmanPredictor
import numpy as np
from numpy.typing import NDArray


def format_value(value: float) -> str:
    """Format ``value``: three significant digits below 1000, whole up to 1e5, else scientific."""
    if not np.isfinite(value):
        return 'n/a'
    if value == 0.0 or 1e-3 <= abs(value) < 1e3:
        return f'{value:.3g}'
    if 1e3 <= abs(value) < 1e5:
        return f'{value:.0f}'
    return f'{value:.2e}'


# ----------------------------------------------------------------------------------------------
# Timing (Table II)


@dataclass(frozen=True)
class Timing:
    """
    Timing of one method.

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


def timing_calls(history: NDArray[np.float64], cfg: BenchConfig,
                 future: NDArray[np.float64] | None = None
                 ) -> dict[str, tuple[str, Callable[[], object]]]:
    """
    Return the calls of Table II for one obstacle, each the call that is scored for accuracy.

    ``forecast()`` is timed whole (its replay of the predictor included). The streaming
    predictor is timed as the node runs it: one call is T_kappa / Ts control periods (update
    and forecast at each, one refit) on the samples of ``future``, divided by the periods. The
    GPs are the paper-style one (per axis, re-optimised from a fixed start) and the fair one
    (one multi-output fit warm-started from its previous fit), on the same history.
    """
    from koopman_nav.prediction.gaussian_process import WarmStartGP
    steps, ts_s = cfg.horizon_steps, cfg.ts_s
    window_s = gp_window_s(ts_s)
    config = KoopmanConfig(ts=ts_s)
    period = config.kappa_samples
    future = history[::-1] if future is None else future
    state = {'next': 0}

    @functools.cache
    def fed_predictor() -> KoopmanPredictor:
        """Return the predictor after update(t, p) with the whole history (built on first call)."""
        predictor = KoopmanPredictor(config=config)
        for index, position in enumerate(history):
            predictor.update(index * ts_s, position)
            if index % period == 0:
                predictor.refit()
            predictor.forecast(steps)
        return predictor

    def periods() -> object:
        predictor = fed_predictor()
        for _ in range(period):
            index = state['next']
            state['next'] += 1
            predictor.update((history.shape[0] + index) * ts_s,
                             future[index % future.shape[0]])
            if index % period == 0:
                predictor.refit()
            result = predictor.forecast(steps)
        return result

    fair = WarmStartGP(window_s=window_s)
    return {
        KOOPMAN_DEFAULT: (f'forecast(history, {steps}) (the mixture replay included)',
                          lambda: forecast(history, steps, ts=ts_s)),
        PERIODS: (f'{period} x (update; forecast({steps})) + 1 refit(), timed together; the '
                  f'table gives 1/{period} of it', periods),
        KOOPMAN_PAPER: (f'forecast(history, {steps}, preset="paper")',
                        lambda: forecast(history, steps, ts=ts_s, preset='paper')),
        CV: (f'forecast(history, {steps}, method="constant_velocity")',
             lambda: forecast(history, steps, ts=ts_s, method='constant_velocity')),
        GP: (f'forecast(history, {steps}, method="gp", '
             f'window_s={format_value(window_s or math.nan)})',
             lambda: forecast(history, steps, ts=ts_s, method='gp', window_s=window_s)),
        GP_FAIR: (f'WarmStartGP(window_s={format_value(window_s or math.nan)}).forecast(history, '
                  f'{steps}, ts)', lambda: fair.forecast(history, steps, ts_s)),
    }


def time_methods(calls: Mapping[str, Callable[[], object]], cfg: BenchConfig,
                 slow_labels: Sequence[str] = ()) -> dict[str, Timing]:
    """
    Time calls in interleaved rounds in thread CPU time, after a warm-up.

    Thread CPU time (``time.thread_time_ns``): the machine is shared, and wall time would count
    the other processes.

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
        start = time.thread_time_ns()
        call()
        durations_ns.append(time.thread_time_ns() - start)
    return durations_ns


@dataclass(frozen=True)
class TimingReport:
    """
    Table II: what was timed and the timings.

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
        """Median time [ms] of ``label`` (NaN if it was not timed); per period for PERIODS."""
        value = self.timings[label].median_ms if label in self.timings else math.nan
        return value / KoopmanConfig().kappa_samples if label == PERIODS else value


def run_timing(cfg: BenchConfig, history_len: int) -> TimingReport:
    """Table II on one history (``history_len`` samples) of ``cfg.timing_trajectory``."""
    run = Run('timing', cfg.timing_trajectory, cfg.target_noise_m, ())
    _, _, measured = sample_run(run, cfg)
    end = min(cfg.timing_sample_index, measured.shape[0] - 1)
    history = measured[max(0, end + 1 - history_len):end + 1]
    calls = timing_calls(history, cfg, measured[end + 1:])
    description = (f'{run.name}, history of {history.shape[0]} samples ending at '
                   f't = {end * cfg.ts_s:.1f} s (1-min load average of the machine when timing '
                   f'started: {os.getloadavg()[0]:.2f})')
    timings = time_methods({label: call for label, (_, call) in calls.items()}, cfg, [GP, GP_FAIR])
    return TimingReport(description, {label: code for label, (code, _) in calls.items()},
                        timings)
