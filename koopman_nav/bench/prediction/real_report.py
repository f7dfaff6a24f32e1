"""Markdown report of the real-data benchmark (:mod:`koopman_nav.bench.prediction.real`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
import statistics
import time

from koopman_nav.bench.prediction.real import (CP, CV, evaluate_sequences, GP_FAIR, GP_PAPER,
                                               GROUPS, KOOPMAN, load_sequences, METHODS, RACING,
                                               RealConfig, SequenceResult, STREAMING, TrackResult)
from koopman_nav.prediction import KoopmanConfig
import numpy as np

ALONE = {'mixture_cv_windows': (), 'mixture_position_windows': (), 'mixture_damping_s': ()}
"""Koopman options: the Koopman expert alone (no baseline expert)."""


@dataclass(frozen=True)
class AblationRow:
    """One row of the real-data ablation: a label, what it changes, its Koopman options."""

    label: str
    change: str
    options: dict


ABLATION = (
    AblationRow('previous default', 'the selection among lag spacings, smoothing windows and '
                'constant velocity on every call / every 5 s, no mixture',
                {**ALONE, 'select_lag_spacings': (5, 10), 'select_savgol_windows': (11, 21, 41),
                 'select_ranks': (5,), 'select_constant_velocity': True}),
    AblationRow('Koopman alone', 'the fixed Koopman fit (7 lags, rank 5), no mixture', ALONE),
    AblationRow('+ CV, CP', 'mixture with constant velocity (6, 10) and constant position '
                '(1, 3) experts', {'mixture_damping_s': ()}),
    AblationRow('default', '+ damped velocity (tau 1, 2, 4 s)', {}),
    AblationRow('default, sharpness 10', 'weights exp(-10 (mse/best - 1))',
                {'mixture_sharpness': 10.0}),
    AblationRow('default, forgetting 0.9', 'shorter memory of the errors',
                {'mixture_forgetting': 0.9}),
)


def _merge(results: Sequence[SequenceResult]) -> TrackResult:
    merged = TrackResult()
    for item in results:
        for name in ('rmse', 'inside', 'call_ns'):
            for label, values in getattr(item.result, name).items():
                getattr(merged, name).setdefault(label, []).extend(values)
        merged.gp_mask.extend(item.result.gp_mask)
        for name in ('streaming_ns', 'streaming_periods', 'matched_ns', 'matched_periods'):
            setattr(merged, name, getattr(merged, name) + getattr(item.result, name))
    return merged


def _mean(result: TrackResult, label: str) -> float:
    values = result.rmse.get(label, [])
    return float(np.mean(values)) if values else float('nan')


def _coverage(result: TrackResult, label: str) -> float:
    values = result.inside.get(label, [])
    return float(np.mean(np.concatenate(values))) if values else float('nan')


def _f(value: float, digits: int = 3) -> str:
    return 'n/a' if not np.isfinite(value) else f'{value:.{digits}g}'


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return (['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
            + ['| ' + ' | '.join(row) + ' |' for row in rows])


def _accuracy_rows(name: str, result: TrackResult, tracks: int) -> list[str]:
    gp_like = result.rmse.get(GP_PAPER, [])
    return ([name, str(tracks), str(len(result.rmse.get(KOOPMAN, [])))]
            + [_f(_mean(result, label)) for label in METHODS]
            + [f'{len(gp_like)}', _f(_coverage(result, KOOPMAN)),
               _f(_coverage(result, STREAMING))])


HEADER = (['data', 'tracks', 'windows'] + list(METHODS)
          + ['GP windows', 'coverage forecast()', 'coverage stream'])


def _targets(groups: dict[str, TrackResult], cfg: RealConfig, coverage: float) -> list[str]:
    rows = []
    for folder, result in groups.items():
        best = min(_mean(result, CV), _mean(result, CP))
        for label in (KOOPMAN, STREAMING):
            value = _mean(result, label)
            ok = value <= best * (1.0 + cfg.tolerance)
            rows.append([f'{GROUPS[folder]}: {label} <= min(CV, CP) x {1 + cfg.tolerance:g}',
                         f'{_f(value)} vs {_f(best)} ({value / best - 1:+.1%})',
                         'PASS' if ok else '**MISS**'])
        if folder == RACING:
            for label in (KOOPMAN, STREAMING):
                gain = 1.0 - _mean(result, label) / _mean(result, CV)
                rows.append([f'{GROUPS[folder]}: {label} >= {cfg.racing_gain:.0%} below CV',
                             f'{gain:.1%} below', 'PASS' if gain >= cfg.racing_gain
                             else '**MISS**'])
        for label in (KOOPMAN, STREAMING):
            share = _coverage(result, label)
            rows.append([f'{GROUPS[folder]}: {label} coverage {coverage:.0%} '
                         f'+- {cfg.coverage_tolerance:.0%}', f'{share:.1%}',
                         'PASS' if abs(share - coverage) <= cfg.coverage_tolerance
                         else '**MISS**'])
    return _table(['target', 'measured', ''], rows)


def _call_ms(result: TrackResult, label: str, statistic: Callable) -> float:
    """Return ``statistic`` (median or mean) of the call times [ms] of ``label``, or NaN."""
    values = result.call_ns.get(label, [])
    return statistic(values) / 1e6 if values else float('nan')


def _period_ms(result: TrackResult) -> tuple[float, float]:
    """Streaming cost per period [ms]: over all periods, and over the GP windows' range."""
    return (result.streaming_ns / max(1, result.streaming_periods) / 1e6,
            result.matched_ns / max(1, result.matched_periods) / 1e6)


def _timing(merged: TrackResult, cfg: RealConfig) -> list[str]:
    streaming_ms, matched_ms = _period_ms(merged)
    rows = [[STREAMING, 'update + refit every T_kappa + forecast(15), per period, amortized '
             f'over all {merged.streaming_periods} periods (each track from its first sample)',
             _f(streaming_ms), ''],
            [STREAMING, f"the same over the {merged.matched_periods} periods from each track's "
             'first origin to its last (the range the GP windows sample)', _f(matched_ms), '']]
    rows += [[label, 'per call', _f(_call_ms(merged, label, statistics.median)),
              _f(_call_ms(merged, label, statistics.fmean))]
             for label in (KOOPMAN, CV, CP, GP_PAPER, GP_FAIR)]
    fair = _call_ms(merged, GP_FAIR, statistics.fmean)
    paper = _call_ms(merged, GP_PAPER, statistics.fmean)
    single = _call_ms(merged, KOOPMAN, statistics.median)
    lines = _table(['method', 'timed', 'median [ms]', 'mean [ms]'], rows)
    lines += ['', _table(['ratio', 'value', ''], [
        ['amortized streaming cost per obstacle and period (all periods)',
         f'{_f(streaming_ms)} ms', 'PASS' if streaming_ms <= cfg.streaming_target_ms
         else '**MISS**'],
        ['fair GP per call / streaming per period (means, GP range)',
         f'{fair / matched_ms:.0f}x',
         'PASS' if fair / matched_ms >= cfg.gp_speedup_target else '**MISS**'],
        ['paper GP per call / streaming per period (means, GP range)',
         f'{paper / matched_ms:.0f}x', ''],
        ['fair GP / forecast() (medians)',
         f'{_call_ms(merged, GP_FAIR, statistics.median) / single:.1f}x', ''],
        ['paper GP / forecast() (medians)',
         f'{_call_ms(merged, GP_PAPER, statistics.median) / single:.1f}x', ''],
    ])]
    return [line for item in lines for line in ([item] if isinstance(item, str) else item)]


def _group_timing(groups: dict[str, TrackResult], cfg: RealConfig) -> list[str]:
    rows = []
    for folder, result in groups.items():
        period_ms, matched_ms = _period_ms(result)
        fair = _call_ms(result, GP_FAIR, statistics.fmean)
        ratio = fair / matched_ms
        rows.append([GROUPS[folder], _f(period_ms), _f(matched_ms),
                     _f(_call_ms(result, KOOPMAN, statistics.median)),
                     _f(_call_ms(result, GP_PAPER, statistics.fmean)),
                     _f(_call_ms(result, GP_FAIR, statistics.median)), _f(fair),
                     f'{ratio:.0f}x', 'PASS' if period_ms <= cfg.streaming_target_ms
                     and ratio >= cfg.gp_speedup_target else '**MISS**'])
    return _table(['data', f'{STREAMING} per period [ms]', 'per period, GP range [ms]',
                   f'{KOOPMAN} median [ms]', f'{GP_PAPER} mean [ms]', f'{GP_FAIR} median [ms]',
                   f'{GP_FAIR} mean [ms]', 'fair GP / per period (means, GP range)',
                   f'<= {cfg.streaming_target_ms:g} ms and >= {cfg.gp_speedup_target:g}x'],
                  rows)


def render_real(results: Sequence[SequenceResult], cfg: RealConfig, wall_s: float,
                ablation: Sequence[tuple[AblationRow, list[SequenceResult]]] = ()) -> str:
    """Return the report: per group and per sequence, targets, timing, coverage, ablation."""
    coverage = KoopmanConfig.from_options(ts=cfg.ts_s, **cfg.options).coverage
    groups = {folder: _merge([r for r in results if r.group == folder])
              for folder in GROUPS if any(r.group == folder for r in results)}
    lines = ['# Real-data prediction benchmark', '',
             f'Ts = {cfg.ts_s:g} s, horizon {cfg.horizon_steps} steps '
             f'({cfg.horizon_steps * cfg.ts_s:g} s), histories of up to {cfg.max_history} '
             f'samples (at least {cfg.min_history_people} for people, '
             f'{cfg.min_history_drones} for drones), iid noise {cfg.noise_std_m:g} m on the '
             f'history, origins every {cfg.origin_spacing} samples; GPs (window '
             f'{cfg.gp_window_s:g} s) on every {cfg.gp_origin_stride}th origin. Mean over '
             f'windows of the 3-s RMSE [m]; coverage: share of predicted steps whose true '
             f'position lies within the radius (target {coverage:.0%}). Wall time '
             f'{wall_s:.0f} s.', '', '## Per group', '']
    rows = [_accuracy_rows(GROUPS[folder], result,
                           sum(r.tracks for r in results if r.group == folder))
            for folder, result in groups.items()]
    lines += _table(HEADER, rows)
    lines += ['', 'On the GP windows only (the same origins for every method):', '']
    gp_rows = []
    for folder, result in groups.items():
        gp_rows.append([GROUPS[folder]] + [_f(_mean(_gp_subset(result), label))
                                           for label in METHODS])
    lines += _table(['data'] + list(METHODS), gp_rows)
    lines += ['', '## Targets', ''] + _targets(groups, cfg, coverage)
    lines += ['', '## Per sequence', '']
    lines += _table(HEADER, [_accuracy_rows(f'{GROUPS[r.group]} {r.name}', r.result, r.tracks)
                             for r in results])
    lines += ['', '## Timing (the scored calls, this run, thread CPU time)', '']
    lines += _timing(_merge(results), cfg)
    lines += ['', 'Per group (young tracks refit at every sample during their warm-up, so the '
              'short pedestrian tracks cost more per period). The GPs run only at origins, so '
              'the ratio divides their mean per call by the streaming cost of the periods of '
              'the same range (first to last origin of each track): both are then averaged '
              'over the same history lengths.', '']
    lines += _group_timing(groups, cfg)
    if ablation:
        lines += ['', '## Ablation (streaming KoopmanPredictor, mean 3-s RMSE [m])', '']
        header = ['setting', 'change'] + [GROUPS[f] for f in groups] + [
            f'{GROUPS[f]} vs min(CV, CP)' for f in groups]
        rows = []
        for row, row_results in ablation:
            merged = {folder: _merge([r for r in row_results if r.group == folder])
                      for folder in groups}
            values = [_mean(merged[f], STREAMING) for f in groups]
            best = [min(_mean(groups[f], CV), _mean(groups[f], CP)) for f in groups]
            rows.append([row.label, row.change] + [_f(v) for v in values]
                        + [f'{v / b - 1:+.1%}' for v, b in zip(values, best)])
        lines += _table(header, rows)
    return '\n'.join(lines)


def _gp_subset(result: TrackResult) -> TrackResult:
    """Return the windows the GPs scored (every gp_origin_stride-th origin of each track)."""
    mask = np.asarray(result.gp_mask, dtype=bool)
    subset = TrackResult()
    for label, values in result.rmse.items():
        subset.rmse[label] = (values if label in (GP_PAPER, GP_FAIR) or mask.size != len(values)
                              else list(np.asarray(values)[mask]))
    return subset


def run_real(directory: Path, out_dir: Path, cfg: RealConfig = RealConfig(), *,
             track_stride: int = 1, ablation: bool = True,
             log: Callable[[str], None] = lambda message: None) -> str:
    """Evaluate, write ``real.md`` into ``out_dir`` and return the report."""
    started = time.perf_counter()
    sequences = load_sequences(directory, cfg.ts_s)
    if not sequences:
        raise FileNotFoundError(f'no sequence under {directory} (expected {sorted(GROUPS)})')
    results = evaluate_sequences(sequences, cfg, track_stride=track_stride, log=log)
    rows = []
    if ablation:
        for row in ABLATION:
            log(f'ablation: {row.label}')
            rows.append((row, evaluate_sequences(
                sequences, replace(cfg, options={**cfg.options, **row.options}),
                methods=(STREAMING,), track_stride=track_stride)))
    report = render_real(results, cfg, time.perf_counter() - started, rows)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / 'real.md').write_text(report + '\n', encoding='utf-8')
    return report
