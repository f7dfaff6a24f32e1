"""Evaluation and aggregation: every method on every run, per-instant errors, summaries."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import concurrent.futures
import contextlib
from dataclasses import dataclass, replace
from itertools import repeat
import time

from koopman_nav.bench.prediction.protocol import (BenchConfig, MethodSpec, prediction_instants,
                                                   Run, sample_run, STREAMING_METHOD)
from koopman_nav.prediction import forecast, KoopmanConfig, KoopmanPredictor
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

# ----------------------------------------------------------------------------------------------
# Evaluation and aggregation


@dataclass(frozen=True)
class InstantErrors:
    """
    Errors of one method on one run.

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
        """Return the rows at the given instants (those this method predicted at)."""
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
    """
    Run one method at every instant and measure its errors against the noise-free truth.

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
    """
    A :class:`KoopmanPredictor` fed every sample of a run in order, as the MPC node feeds it.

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
    """
    Per-instant metrics over the horizon.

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
    """
    Aggregate of per-instant metrics over the instants of one or several runs.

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
    """
    Pool the instants of several runs and average their per-instant metrics.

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
    """
    Sample a run and evaluate every method on it at the run's prediction instants.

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
