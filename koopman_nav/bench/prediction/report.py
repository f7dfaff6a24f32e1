"""Markdown report of the synthetic benchmark: Tables I/II, targets, failures."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
import importlib.metadata
import os
import platform

from koopman_nav.bench import trajectories as traj
from koopman_nav.bench.prediction.evaluation import group, RunResult, summarize, Summary
from koopman_nav.bench.prediction.protocol import (BenchConfig, CV, GP, GP_FAIR, history_label,
                                                   KOOPMAN_DEFAULT, koopman_window_s,
                                                   lifting_label, MAIN_LABELS, PAPER_FAMILIES,
                                                   PAPER_TABLE_I, PAPER_TABLE_II_MS, PERIODS,
                                                   PRESET_STYLES, Run, STREAMING)
from koopman_nav.bench.prediction.timing import format_value, TimingReport
from koopman_nav.prediction import KoopmanConfig
import numpy as np

# ----------------------------------------------------------------------------------------------
# Report


def _ratio(value: float) -> str:
    """Format a speed ratio such as '2327x'."""
    return f'{value:.0f}x' if np.isfinite(value) else 'n/a'


def _triple(summary: Summary) -> str:
    """'RMSE / MAE / Max' of a summary."""
    return ' / '.join(format_value(v) for v in summary.metrics)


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
    window_s = format_value(koopman_window_s(cfg.ts_s))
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
             "paper's (circle and planar figure-eight of Gerono).", '']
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
    lines += ["The paper's Table I (Gazebo, LiDAR noise 0.01 m; horizon and aggregation not "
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
    """Return whether ``a`` is strictly below ``b`` on RMSE, MAE and Max."""
    return all(x < y for x, y in zip(a.metrics, b.metrics))


def evaluate_targets(results: Sequence[RunResult], timing: TimingReport, cfg: BenchConfig
                     ) -> tuple[list[TargetRow], list[list[str]]]:
    """
    Evaluate the issue's targets; return them and the per-trajectory rows behind them.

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
                              f'{format_value(rmse)} m', f'<= {target:g} m', bool(rmse <= target)))
    n = len(target_runs)
    rows += [
        TargetRow('Koopman (default) below the GP on RMSE, MAE and Max, per trajectory',
                  f'{beats_gp}/{n}', f'{n}/{n}', beats_gp == n),
        TargetRow('Koopman (default) below constant velocity on RMSE, MAE and Max, per '
                  'trajectory', f'{beats_cv}/{n}', f'{n}/{n}', beats_cv == n),
        TargetRow(f'Koopman (default) instants with an error > {cfg.blowup_m:g} m (or failed)',
                  str(blowups), '0', blowups == 0),
    ]
    period_ms, forecast_ms = timing.median_ms(PERIODS), timing.median_ms(KOOPMAN_DEFAULT)
    fair_ms, gp_ms = timing.median_ms(GP_FAIR), timing.median_ms(GP)
    rows += [
        TargetRow(f'{PERIODS}: update, forecast and 1/{KoopmanConfig().kappa_samples} refit per '
                  f'obstacle (forecast(): {format_value(forecast_ms)} ms per call)',
                  f'{format_value(period_ms)} ms', f'<= {cfg.koopman_time_target_ms:g} ms',
                  bool(period_ms <= cfg.koopman_time_target_ms)),
        TargetRow(f'{GP_FAIR} / {PERIODS}, same run (paper-style GP: '
                  f'{_ratio(gp_ms / period_ms)}; fair GP / forecast(): '
                  f'{_ratio(fair_ms / forecast_ms)})',
                  _ratio(fair_ms / period_ms), f'>= {cfg.gp_speedup_target:g}x',
                  bool(fair_ms / period_ms >= cfg.gp_speedup_target)),
    ]
    return rows, per_trajectory


def render_targets(results: Sequence[RunResult], timing: TimingReport,
                   cfg: BenchConfig) -> list[str]:
    """Targets table (PASS/MISS) and its per-trajectory rows."""
    rows, per_trajectory = evaluate_targets(results, timing, cfg)
    lines = ['## Targets', '',
             f'sigma = {cfg.target_noise_m:g} m, horizon {cfg.horizon_steps} steps '
             f'({cfg.horizon_steps * cfg.ts_s:g} s), circles and Gerono figure-eights of the grid '
             f'above, judged on {KOOPMAN_DEFAULT} (forecast(), the call scored in Table I; '
             f'{STREAMING} in Table I is the same predictor run as the MPC node runs it). The '
             'timing rows come from Table II and time those same calls: the streaming predictor '
             'per control period, amortized (update and forecast every period, a refit every '
             'T_kappa = 1 s), against the fair GP.', '']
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
        scale = timing.median_ms(label) / measured.median_ms if measured.median_ms else 1.0
        spread = (f'{format_value(min(measured.round_medians_ms) * scale)} - '
                  f'{format_value(max(measured.round_medians_ms) * scale)}'
                  if measured.round_medians_ms else 'n/a')
        rows.append([label, f'`{timing.codes[label]}`', format_value(timing.median_ms(label)),
                     spread, str(measured.calls), _ratio(gp_ms / timing.median_ms(label)),
                     measured.failure.replace('|', '/') or '-'])
    lines = ['## Table II: time per prediction', '',
             f'One obstacle, the scored calls ({cfg.horizon_steps} steps) on '
             f'{timing.description}. '
             f'{cfg.timing_rounds} interleaved rounds in this process (every method once per '
             'round, after an untimed warm-up), BLAS/OpenMP on 1 thread, '
             'thread CPU time (time.thread_time_ns) around each call; the median is the median of '
             f'the round medians; {PERIODS} is 1/{KoopmanConfig().kappa_samples} of its call.',
             '']
    lines += _table(['method', 'call', 'median [ms]', 'range of round medians [ms]',
                     'timed calls', 'GP / this', 'failure'], rows)
    lines += ['', f'The paper\'s Table II: Koopman {PAPER_TABLE_II_MS["Koopman"]:g} ms, GP '
              f'{PAPER_TABLE_II_MS["GP"]:g} ms (ratio '
              f'{PAPER_TABLE_II_MS["GP"] / PAPER_TABLE_II_MS["Koopman"]:.0f}x), on an AMD Ryzen 9 '
              '3900X.', '']
    return lines


def render_figure_tables(results: Sequence[RunResult], cfg: BenchConfig) -> list[str]:
    """Return the numbers behind Figs. 4 and 5 (mean RMSE over instants, paper noise)."""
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
            rows.append([f'{label} ({format_value(window_s)} s)'] + [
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
    """
    Return the whole report as markdown.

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
