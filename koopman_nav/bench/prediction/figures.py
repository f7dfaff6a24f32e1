"""
The data of Figs. 4 and 5 of the synthetic benchmark, drawn by :mod:`koopman_nav.figures`.

Fig. 4: the mean error against the prediction step for the lifts p, pv, pva (both presets) on
the paper's families, and the paths they predict at one instant; Fig. 5: the error against the
step per method, and the RMSE against the history length O.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from koopman_nav.bench.prediction.evaluation import (group, mean_error_per_step, RunResult,
                                                     summarize)
from koopman_nav.bench.prediction.protocol import (BenchConfig, history_label, lifting_label,
                                                   lifting_methods, MAIN_LABELS, PAPER_FAMILIES,
                                                   prediction_instants, PRESET_STYLES, sample_run)
from koopman_nav.figures import Curve, history_figure, lifting_figure
from koopman_nav.prediction import forecast
import numpy as np
from numpy.typing import NDArray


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


def plot_fig4(results: Sequence[RunResult], cfg: BenchConfig, history_len: int,
              path: Path) -> None:
    """
    Draw Fig. 4 to the PNG ``path``: error vs step for the lifts, and one predicted path.

    ``results``: the accuracy runs (the circle and Gerono runs at ``cfg.paper_noise_m`` are
    drawn); ``history_len``: the history samples the methods get (for the path).
    """
    steps = np.arange(1, cfg.horizon_steps + 1)
    panels = []
    for family in PAPER_FAMILIES:
        curves = []
        for preset, style in PRESET_STYLES.items():
            for color, lift in enumerate(cfg.liftings):
                label = lifting_label(preset, lift)
                found = group(results, label, family=family, noise_std_m=cfg.paper_noise_m)
                curves.append(Curve(label, steps, mean_error_per_step(found), style,
                                    color=f'C{color}', marker='.'))
        panels.append((f'{family}, sigma = {cfg.paper_noise_m:g} m', curves))
    name, past, future, predictions = path_snapshot(results, cfg, history_len)
    snapshot = [Curve('measured history', past[:, 0], past[:, 1], '.', color='0.6',
                      markersize=3),
                Curve('true future', future[:, 0], future[:, 1], 'k-', linewidth=2.5)]
    for preset, style in PRESET_STYLES.items():
        for color, lift in enumerate(cfg.liftings):
            label = lifting_label(preset, lift)
            if label in predictions:
                snapshot.append(Curve(label, predictions[label][:, 0], predictions[label][:, 1],
                                      style, color=f'C{color}', marker='.', markersize=4))
    lifting_figure(path, panels, cfg.horizon_steps, name, snapshot)


def plot_fig5(results: Sequence[RunResult], cfg: BenchConfig, path: Path) -> None:
    """
    Draw Fig. 5 to the PNG ``path``: error vs step per method, and error vs history length O.

    ``results``: the accuracy runs (the circle and Gerono runs at ``cfg.paper_noise_m`` are
    drawn).
    """
    steps = np.arange(1, cfg.horizon_steps + 1)
    noise = cfg.paper_noise_m
    panels = [(f'{family}, sigma = {noise:g} m',
               [Curve(label, steps, mean_error_per_step(group(results, label, family=family,
                                                              noise_std_m=noise)), marker='.')
                for label in MAIN_LABELS])
              for family in PAPER_FAMILIES]
    counts = np.asarray(cfg.history_vectors_sweep)
    sweep = []
    for preset, style in PRESET_STYLES.items():
        for color, family in enumerate(PAPER_FAMILIES):
            rmse = [summarize(group(results, history_label(preset, count), family=family,
                                    noise_std_m=noise), cfg.blowup_m).rmse_m
                    for count in counts]
            sweep.append(Curve(f'{preset}, {family}', counts, rmse, style, color=f'C{color}',
                               marker='o'))
    history_figure(path, panels, cfg.horizon_steps, counts, sweep, noise)
