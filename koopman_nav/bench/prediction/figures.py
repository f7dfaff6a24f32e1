"""Figures 4 and 5 of the synthetic benchmark."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from koopman_nav.bench.prediction.evaluation import (group, mean_error_per_step, RunResult,
                                                     summarize)
from koopman_nav.bench.prediction.protocol import (BenchConfig, history_label, lifting_label,
                                                   lifting_methods, MAIN_LABELS, PAPER_FAMILIES,
                                                   prediction_instants, PRESET_STYLES, sample_run)
from koopman_nav.prediction import forecast
from matplotlib.axes import Axes
from matplotlib.figure import Figure
import numpy as np
from numpy.typing import NDArray

# ----------------------------------------------------------------------------------------------
# Figures


def path_snapshot(results: Sequence[RunResult], cfg: BenchConfig, history_len: int
                  ) -> tuple[str, NDArray[np.float64], NDArray[np.float64],
                             dict[str, NDArray[np.float64]]]:
    """
    Predictions of the Fig. 4 settings at the middle instant of the first Gerono run.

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
    """
    Fig. 4: error vs step for the lifts p, pv, pva (both presets), and one predicted path.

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
    """
    Fig. 5: error vs prediction step per method, and error vs history length O.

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
