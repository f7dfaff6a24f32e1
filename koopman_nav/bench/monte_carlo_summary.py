"""
The Monte Carlo benchmark's attribution of failures and its summary table.

A failed run is attributed to a category (:data:`CATEGORIES`) by the two references flown on the
same mission: ``oracle`` (the true future of the tracked obstacles) and ``oracle_truth`` (the
true future of every obstacle in range, no perception, no tracker). The definitions and why:
docs/monte_carlo.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import math
import statistics
from typing import Any

from koopman_nav.evaluate import ORACLE
from koopman_nav.sim.faults import FaultSpec
import numpy as np

ORACLE_TRUTH = 'oracle_truth'  # variant: the oracle with truth perception
CATEGORIES = ('infeasible', 'perception/tracking', 'prediction', 'planner')
CLEARANCE_PERCENTILES = (5.0, 50.0)  # [%]
PERCENT = 100.0


def attribute(runs: Mapping[str, Mapping[str, Any]], variant: str) -> str | None:
    """
    Return the category (:data:`CATEGORIES`) of ``variant``'s failure on one mission.

    None when it succeeded or when the references needed are missing (docs/monte_carlo.md).
    """
    run = runs[variant]
    if run.get('success'):
        return None
    truth, tracked = runs.get(ORACLE_TRUTH), runs.get(ORACLE)
    if truth is None or (variant != ORACLE_TRUTH and tracked is None):
        return None
    if not truth.get('success'):
        return 'infeasible'
    if variant == ORACLE_TRUTH:
        return 'planner'  # cannot happen: truth succeeded
    if not tracked.get('success'):
        return 'perception/tracking'
    failure = run.get('failure') or {}
    if failure.get('kind') == 'collision':
        if not failure.get('tracked'):
            return 'perception/tracking'
        error = failure.get('prediction_error_m')
        if error is not None and error > failure.get('margin_m', 0.0):
            return 'prediction'
    return 'planner'


@dataclass
class Row:
    """One line of the summary table: a variant over every mission."""

    variant: str
    runs: int = 0
    successes: int = 0
    collision_runs: int = 0
    ground_runs: int = 0
    timeouts: int = 0
    crashed: int = 0
    hung: int = 0
    clearances: list[float] = field(default_factory=list)
    fallbacks: int = 0
    categories: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CATEGORIES, 0))
    ages: list[Mapping[str, Any]] = field(default_factory=list)


def summarize(missions: Sequence[Mapping[str, Any]], variants: Sequence[str]) -> list[Row]:
    """Return the table rows, in the order of ``variants``."""
    rows = {variant: Row(variant) for variant in variants}
    for mission in missions:
        for variant in variants:
            run = mission['runs'].get(variant)
            if run is None:
                continue
            row = rows[variant]
            row.runs += 1
            row.successes += bool(run.get('success'))
            row.crashed += run.get('status') == 'crashed'
            row.hung += run.get('status') == 'hung'
            if run.get('status') == 'ok':
                row.collision_runs += (run['collisions'] or 0) > (run['ground_collisions'] or 0)
                row.ground_runs += (run['ground_collisions'] or 0) > 0
                row.timeouts += not run['reached_goal'] and not run['collisions']
                row.fallbacks += run['fallbacks'] or 0
                if run['min_clearance_m'] is not None:
                    row.clearances.append(run['min_clearance_m'])
                if run.get('prediction_by_age'):
                    row.ages.append(run['prediction_by_age'])
            category = mission['attribution'].get(variant)
            if category is not None:
                row.categories[category] += 1
    return list(rows.values())


def _fmt(value: float | None, digits: int = 2) -> str:
    """Format ``value`` with ``digits`` decimals, '-' when None or not finite."""
    return '-' if value is None or not math.isfinite(value) else f'{value:.{digits}f}'


def render_table(rows: Sequence[Row]) -> str:
    """Return the Markdown summary table."""
    header = ('| variant | reached without collision | obstacle collisions | ground | '
              'time-outs | crashed / hung | clearance p5 / p50 / min [m] | MPC fallbacks | '
              + ' | '.join(CATEGORIES) + ' |')
    lines = [header, '|' + '---|' * (header.count('|') - 1)]
    for row in rows:
        if row.clearances:
            p5, p50 = np.percentile(row.clearances, CLEARANCE_PERCENTILES)
            low = min(row.clearances)
        else:
            p5 = p50 = low = None
        lines.append(
            f'| {row.variant} | {row.successes}/{row.runs} | {row.collision_runs} | '
            f'{row.ground_runs} | {row.timeouts} | {row.crashed} / {row.hung} | '
            f'{_fmt(p5)} / {_fmt(p50)} / {_fmt(low)} | {row.fallbacks} | '
            + ' | '.join(str(row.categories[c]) for c in CATEGORIES) + ' |')
    return '\n'.join(lines)


def render_age_table(rows: Sequence[Row]) -> str:
    """
    Return the Markdown table of the prediction error by track age (:func:`pool_age_figures`).

    Per variant: the share of the scored predictions made from tracks younger than 12 samples,
    and per age bin the RMSE over the horizon / 1 s ahead / 3 s ahead [m]. Empty without
    figures (runs recorded before they existed, or only the truth oracle's).
    """
    pooled = [(row.variant, pool_age_figures(row.ages)) for row in rows]
    pooled = [(variant, figures) for variant, figures in pooled if figures['predictions']]
    if not pooled:
        return ''
    labels = list(pooled[0][1]['bins'])
    header = ('| variant | predictions | from tracks < 12 samples | '
              + ' | '.join(f'RMSE {label} samples: horizon / 1 s / 3 s [m]' for label in labels)
              + ' |')
    lines = [header, '|' + '---|' * (header.count('|') - 1)]
    for variant, figures in pooled:
        cells = []
        for label in labels:
            entry = figures['bins'][label]
            cells.append(f"{_fmt(entry['rmse_m'])} / {_fmt(entry.get('rmse_1s_m'))} / "
                         f"{_fmt(entry.get('rmse_3s_m'))} ({entry['predictions']})")
        share = figures['young_share']
        young = _fmt(None if share is None else PERCENT * share, 1)
        lines.append(f'| {variant} | {figures["predictions"]} | {young} % | '
                     + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def render_report(missions: Sequence[Mapping[str, Any]], variants: Sequence[str], seed: int,
                  wall_s: float, jobs: int, dask_scheduler: Any, faults: FaultSpec | None,
                  solver_time_limit_s: float | None) -> str:
    """Return the summary: how it was run and the table."""
    where = f'Dask scheduler {dask_scheduler}' if dask_scheduler is not None else (
        f'{jobs} local process(es)')
    budget = ("the parameter file's solver budget" if solver_time_limit_s is None else
              f'solver budget lifted to {solver_time_limit_s:g} s')
    rows = summarize(missions, variants)
    ages = render_age_table(rows)
    fault_text = 'no faults' if faults is None or not faults.any else (
        'faults ' + ', '.join(f'{k} {v:g}' for k, v in faults.to_dict().items()))
    return '\n'.join([
        '# Monte Carlo benchmark', '',
        f'{len(missions)} random missions of seed {seed}; {where}; {budget}; {fault_text}; '
        f'wall time {wall_s:.0f} s.', '', render_table(rows), ''] + (
            ['Closed-loop prediction error by track age (the samples of history a prediction '
             'was made from; in brackets the predictions):', '', ages, ''] if ages else []))


def success_rates(groups: Sequence[Sequence[Mapping[str, Any]]], variants: Sequence[str]
                  ) -> dict[str, list[float]]:
    """Return {variant: success rate [%] in each group of missions} (NaN for an empty group)."""
    rates: dict[str, list[float]] = {}
    for variant in variants:
        rates[variant] = []
        for chosen in groups:
            outcomes = [bool(m['runs'][variant].get('success')) for m in chosen
                        if variant in m['runs']]
            rates[variant].append(PERCENT * statistics.fmean(outcomes) if outcomes else np.nan)
    return rates


def speed_groups(missions: Sequence[Mapping[str, Any]], edges: Sequence[float]
                 ) -> list[list[Mapping[str, Any]]]:
    """Group the missions by their fastest mover's speed [m/s], the last bin open-ended."""
    groups = []
    for x in range(len(edges) - 1):
        groups.append([m for m in missions if edges[x] <= m['features']['max_speed_m_s']
                       < edges[x + 1] or (x == len(edges) - 2
                                          and m['features']['max_speed_m_s'] >= edges[-1])])
    return groups


def run_clearances(missions: Sequence[Mapping[str, Any]], variants: Sequence[str]
                   ) -> dict[str, list[float]]:
    """Return {variant: the minimum clearance [m] of each of its runs that has one}."""
    return {v: [m['runs'][v]['min_clearance_m'] for m in missions if v in m['runs']
                and m['runs'][v].get('min_clearance_m') is not None] for v in variants}


def pool_age_figures(figures: Sequence[Mapping[str, Any] | None]) -> dict[str, Any]:
    """
    Pool the runs' ``prediction_by_age`` figures (koopman_nav.evaluator.metrics).

    The counts add up; each RMSE is recombined from its count, so the pooled figure is the RMSE
    over every scored prediction of the runs. Runs without the figure are left out.
    """
    figures = [f for f in figures if f]
    predictions = sum(f['predictions'] for f in figures)
    young = sum((f['young_share'] or 0.0) * f['predictions'] for f in figures)
    bins: dict[str, dict[str, Any]] = {}
    for figure in figures:
        for label, entry in figure['bins'].items():
            pooled = bins.setdefault(label, {})
            for key, value in entry.items():
                if key.startswith('rmse_'):
                    count_key = 'distances' if key == 'rmse_m' else (
                        'scored_' + key[len('rmse_'):-len('_m')])
                    pooled.setdefault('_' + key, 0.0)
                    pooled['_' + key] += (value or 0.0) ** 2 * entry[count_key]
                else:
                    pooled[key] = pooled.get(key, 0) + value
    for pooled in bins.values():
        for key in [k for k in pooled if k.startswith('_')]:
            name = key[1:]
            count_key = 'distances' if name == 'rmse_m' else (
                'scored_' + name[len('rmse_'):-len('_m')])
            total = pooled.pop(key)
            pooled[name] = math.sqrt(total / pooled[count_key]) if pooled[count_key] else None
    return {'runs': len(figures), 'predictions': predictions,
            'young_share': young / predictions if predictions else None, 'bins': bins}
