"""
Ablation of the Koopman predictor: from the paper's pipeline to the default, one change a row.

Run ``python -m koopman_nav.bench.ablation [--quick] [--out FILE]``. Every row is a set of
``KoopmanConfig`` options evaluated with the protocol of :mod:`koopman_nav.bench.prediction`
(same trajectories, noise, instants, horizon and aggregation) at the targets' noise level, so
each choice the README documents has its measured effect next to it. Prints a Markdown table
and writes it to FILE (default ``results/prediction/ablation.md``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
import sys
import time

from koopman_nav.bench.prediction.evaluation import evaluate_runs, group, limit_threads, summarize
from koopman_nav.bench.prediction.protocol import (BenchConfig, FULL, history_samples, MethodSpec,
                                                   NO_SELECTION, QUICK, Run, trajectory_families)

THREE_LAGS = {'delay_lags': (0, 3, 6)}
ALONE = {**NO_SELECTION, 'mixture_cv_windows': (), 'mixture_position_windows': (),
         'mixture_damping_s': ()}
"""The Koopman fit alone: no online selection and no mixture with baseline experts."""
SELECTING = {'select_lag_spacings': (5, 10), 'select_savgol_windows': (11, 21, 41),
             'select_ranks': (5,)}
"""The online choice of lag spacing and smoothing window of the previous default."""


@dataclass(frozen=True)
class Setting:
    """One ablation row: a label, what it changes, and its ``forecast`` options."""

    label: str
    change: str
    options: dict


SETTINGS = (
    Setting('paper', "preset='paper' (O = 10, pairs 1 s apart, K_tilde^(1/5), psi_pva)",
            {'preset': 'paper'}),
    Setting('A', 'every consecutive pair, K at Ts; 3 lags; rank 5; constant observable; 30 s',
            {**THREE_LAGS, **ALONE}),
    Setting('B', 'A with 7 lags 1 s apart (0, 5, ..., 30 samples)', {**ALONE}),
    Setting('B, rank 7', 'B with rank 7 instead of 5', {**ALONE, 'rank': 7}),
    Setting('B, full rank', 'B without truncation (rank 0)', {**ALONE, 'rank': 0}),
    Setting('B, no constant', 'B without the constant observable',
            {**ALONE, 'constant_observable': False}),
    Setting('B, no smoothing', 'B without the Savitzky-Golay filter',
            {**ALONE, 'savgol_window': 0}),
    Setting('B, shift rollout', "B with rollout='shift'", {**ALONE, 'rollout': 'shift'}),
    Setting('C', 'B with the online choice of lag spacing (5, 10) and smoothing (11, 21, 41)',
            {**ALONE, **SELECTING}),
    Setting('previous default', 'C with constant velocity among the validated candidates',
            {**ALONE, **SELECTING, 'select_constant_velocity': True}),
    Setting('default', 'B in the online mixture with constant velocity (6, 10), constant '
            'position (1, 3) and damped velocity (1, 2, 4 s) experts', {}),
    Setting('default + selection', 'the default with the Koopman expert selecting as C',
            {**SELECTING}),
)

FAMILIES = ('circle', 'gerono', 'random', 'bernoulli')
SLOW_LARGE_EIGHT = 'gerono a=5 v=0.5'


def run_ablation(cfg: BenchConfig, log=lambda message: None) -> str:
    """Evaluate every setting; return the Markdown report."""
    started = time.perf_counter()
    methods = tuple(MethodSpec(s.label, 'koopman', s.options) for s in SETTINGS)
    runs = tuple(Run(family, trajectory, cfg.target_noise_m, methods)
                 for family, trajectories in trajectory_families(cfg).items()
                 if family in FAMILIES for trajectory in trajectories)
    history_len = history_samples(cfg, runs)
    results = evaluate_runs(runs, cfg, history_len, log)
    slow = [r for r in results if r.run.trajectory.name == SLOW_LARGE_EIGHT]
    header = ['setting', 'change'] + [f'{family} RMSE [m]' for family in FAMILIES] + [
        f'{SLOW_LARGE_EIGHT} RMSE [m]', 'instants > 5 m']
    rows = []
    for setting in SETTINGS:
        cells = [setting.label, setting.change]
        blowups = 0
        for family in FAMILIES:
            summary = summarize(group(results, setting.label, family=family), cfg.blowup_m)
            cells.append(f'{summary.rmse_m:.3g}')
            blowups += summary.blowups + summary.failures
        if slow:
            cells.append(f'{summarize(group(slow, setting.label), cfg.blowup_m).rmse_m:.3g}')
        else:
            cells.append('n/a')
        cells.append(str(blowups))
        rows.append(cells)
    lines = ['# Ablation of the Koopman predictor', '',
             f'sigma = {cfg.target_noise_m:g} m, horizon {cfg.horizon_steps} steps '
             f'({cfg.horizon_steps * cfg.ts_s:g} s), {len(runs)} runs '
             f'({", ".join(FAMILIES)}), the protocol of koopman_nav.bench.prediction; RMSE is '
             'the mean over instants of the per-instant RMSE over the horizon. Wall time '
             f'{time.perf_counter() - started:.0f} s.', '',
             '| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(cells) + ' |' for cells in rows]
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m koopman_nav.bench.ablation [--quick] [--out FILE]``."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='the reduced grid of --quick')
    parser.add_argument('--out', type=Path, default=Path('results/prediction/ablation.md'),
                        help='Markdown output (default: results/prediction/ablation.md)')
    args = parser.parse_args(argv)
    cfg = replace(QUICK if args.quick else FULL, noise_levels_m=(FULL.target_noise_m,))
    limit_threads()
    report = run_ablation(cfg, log=lambda message: print(message, file=sys.stderr, flush=True))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report + '\n', encoding='utf-8')
    print(report)
    return 0


if __name__ == '__main__':
    sys.exit(main())
