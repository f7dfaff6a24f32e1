"""
The benchmarks' figures: Monte Carlo success rates and clearances, MPC scaling, Figs. 4 and 5.

The benchmarks compute every number (:mod:`koopman_nav.bench.monte_carlo`,
:mod:`koopman_nav.bench.mpc`, :mod:`koopman_nav.bench.prediction.figures`) and pass the arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from koopman_nav.figures.mission import FIGURE_DPI, pyplot
import numpy as np
from numpy.typing import ArrayLike

PERCENT = 100.0
HIST_BINS = 30  # [-] bins of the clearance histogram
SCALING_DPI = 110  # the MPC and prediction benchmarks' figures
BACKEND_STYLES = ('-o', '-^', '--s', ':x')  # line style per backend, in the benchmark's order


@dataclass(frozen=True)
class Curve:
    """
    One line of a plot: ``label``, the data ``x`` and ``y``, and its matplotlib style.

    ``fmt`` (a format string such as '--'), ``color``, ``marker``, ``markersize`` and
    ``linewidth`` are passed to ``Axes.plot`` when set (empty or None: matplotlib's default).
    """

    label: str
    x: ArrayLike
    y: ArrayLike
    fmt: str = ''
    color: str | None = None
    marker: str | None = None
    markersize: float | None = None
    linewidth: float | None = None

    def draw(self, axes: Any) -> None:
        """Plot this curve on ``axes``."""
        options = {key: value for key, value in (('color', self.color), ('marker', self.marker),
                                                 ('markersize', self.markersize),
                                                 ('linewidth', self.linewidth))
                   if value is not None}
        args = (self.x, self.y, self.fmt) if self.fmt else (self.x, self.y)
        axes.plot(*args, **options, label=self.label)


def success_rate_figure(path: Path, xs: Sequence[float], rates: Mapping[str, Sequence[float]],
                        xlabel: str, xticklabels: Sequence[str] | None = None) -> Path:
    """
    Plot the success rate [%] against ``xs``, one line per variant, and save it to ``path``.

    ``rates``: {variant: rate per x [%]} (NaN where no mission falls in the bin), in legend
    order; ``xticklabels``: the tick labels at ``xs`` (default: the values).
    """
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(7, 4))
    for variant, values in rates.items():
        axes.plot(xs, values, marker='o', label=variant)
    if xticklabels is not None:
        axes.set_xticks(xs, xticklabels)
    axes.set_xlabel(xlabel)
    axes.set_ylabel('reached without collision [%]')
    axes.set_ylim(0, PERCENT + 5)
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize='small')
    figure.tight_layout()
    figure.savefig(path, dpi=FIGURE_DPI)
    plt.close(figure)
    return path


def clearance_histogram(path: Path, clearances: Mapping[str, Sequence[float]]) -> Path:
    """
    Plot the histogram of the runs' minimum clearance [m] per variant and save it to ``path``.

    ``clearances``: {variant: the runs' minimum clearances [m]}; the bins span all of them.
    """
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(7, 4))
    finite = [x for values in clearances.values() for x in values]
    if finite:
        bins = np.linspace(min(finite), max(finite), HIST_BINS)
        for variant, values in clearances.items():
            axes.hist(values, bins=bins, histtype='step', label=variant)
    axes.axvline(0.0, color='k', linewidth=1)
    axes.set_xlabel('minimum clearance of a run [m] (< 0: collision)')
    axes.set_ylabel('runs')
    axes.legend(fontsize='small')
    figure.tight_layout()
    figure.savefig(path, dpi=FIGURE_DPI)
    plt.close(figure)
    return path


def mpc_scaling_figure(path: Path, obstacle_counts: Sequence[int], horizons: Sequence[int],
                       backends: Sequence[str],
                       p50_ms: Mapping[tuple[int, str], Sequence[float]]) -> None:
    """
    Plot the p50 plan() time [ms] against M, one line per H and backend, and save it.

    ``p50_ms[(H, backend)]``: the p50 plan() time at each of ``obstacle_counts`` [ms].
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7.5, 4.5))
    axes = figure.subplots()
    for horizon in horizons:
        for backend, style in zip(backends, BACKEND_STYLES):
            axes.plot(obstacle_counts, p50_ms[horizon, backend], style,
                      label=f'{backend} H={horizon}')
    axes.set_yscale('log')
    axes.set_xlabel('obstacles M')
    axes.set_ylabel('plan() p50 [ms]')
    axes.set_title('MPC solve time per backend')
    axes.grid(True, which='both', alpha=0.3)
    axes.legend(fontsize=7, ncol=2)
    figure.tight_layout()
    figure.savefig(path, dpi=SCALING_DPI)


def _step_panels(axes: Sequence[Any], panels: Sequence[tuple[str, Sequence[Curve]]],
                 horizon_steps: int, legend_size: float) -> None:
    """Draw error-against-step panels: (title, curves) each, log scale, mu = 1..N."""
    for ax, (title, curves) in zip(axes, panels):
        for curve in curves:
            curve.draw(ax)
        ax.set_xlabel('prediction step mu')
        ax.set_ylabel('mean error e_mu [m]')
        ax.set_yscale('log')
        ax.set_title(title, fontsize=10)
        ax.grid(True, which='both', alpha=0.3)
        ax.set_xlim(1, horizon_steps)
        ax.legend(fontsize=legend_size)


def lifting_figure(path: Path, panels: Sequence[tuple[str, Sequence[Curve]]],
                   horizon_steps: int, snapshot_title: str, snapshot: Sequence[Curve]) -> None:
    """
    Draw the prediction benchmark's Fig. 4 (the lifting functions) and save it to ``path``.

    ``panels``: two error-against-step panels, (title, curves of mean error e_mu [m] over
    mu = 1..``horizon_steps``); ``snapshot``: the curves (x, y [m]) of the third panel, a
    measured history, the true future and the predicted paths at one instant.
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.6), layout='constrained')
    axes = figure.subplots(1, 3)
    _step_panels(axes[:2], panels, horizon_steps, 7)
    ax = axes[2]
    for curve in snapshot:
        curve.draw(ax)
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(snapshot_title, fontsize=10)
    ax.legend(fontsize=7)
    figure.suptitle('Fig. 4: lifting functions psi_p, psi_pv, psi_pva')
    figure.savefig(path, dpi=SCALING_DPI)


def history_figure(path: Path, panels: Sequence[tuple[str, Sequence[Curve]]],
                   horizon_steps: int, counts: Sequence[int], sweep: Sequence[Curve],
                   noise_m: float) -> None:
    """
    Draw the prediction benchmark's Fig. 5 (step and history length) and save it to ``path``.

    ``panels``: two error-against-step panels, as :func:`lifting_figure`'s; ``sweep``: the mean
    RMSE [m] against the history length O (``counts``), at measurement noise ``noise_m`` [m].
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.6), layout='constrained')
    axes = figure.subplots(1, 3)
    _step_panels(axes[:2], panels, horizon_steps, 8)
    ax = axes[2]
    for curve in sweep:
        curve.draw(ax)
    ax.set_xlabel('history length O (history_vectors, 1 s apart)')
    ax.set_ylabel(f'mean RMSE over {horizon_steps} steps [m]')
    ax.set_yscale('log')
    ax.set_xticks(counts)
    ax.grid(True, which='both', alpha=0.3)
    ax.set_title(f'history length, sigma = {noise_m:g} m', fontsize=10)
    ax.legend(fontsize=8)
    figure.suptitle('Fig. 5: prediction step and history length')
    figure.savefig(path, dpi=SCALING_DPI)
