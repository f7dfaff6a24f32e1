"""
MPC planner benchmark: solve time of the DAQP, OSQP and CVXPY backends, ratios and targets.

Run ``python -m koopman_nav.bench.mpc [--quick] [--targets-only] [--out DIR]``. It prints a
Markdown report and writes ``report.md`` and ``scaling.png`` to DIR (default ``results/mpc``).

For every horizon H and obstacle count M, seeded closed-loop episodes (a UAV at rest 20 m from
its goal, M obstacles crossing its route) record the planner's instances; every backend re-plans
the same instances in order, taking turns episode by episode, and ``MpcPlanner.plan`` is timed.
The targets are measured on a larger set of the target cell, replayed again under load (the
commands must be bit-identical), and a last table compares cost weights. BLAS runs
single-threaded. The protocol in full and why: docs/design/benchmarks.md, "MPC benchmark".
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import math
import os
from pathlib import Path
import platform
import sys

from koopman_nav.bench.mpc_episodes import (BenchConfig, FULL, make_episodes, QUICK, weight_study,
                                            WEIGHT_VARIANTS)
from koopman_nav.bench.mpc_timing import (load_check, LoadCheck, run_grid, run_targets,
                                          target_episodes, Timing)
import numpy as np
from threadpoolctl import threadpool_limits

__all__ = ['BenchConfig', 'FULL', 'load_check', 'main', 'make_episodes', 'plot_scaling', 'QUICK',
           'render_report', 'run_grid', 'run_targets', 'target_episodes', 'WEIGHT_VARIANTS',
           'weight_study']


def _load_average() -> str:
    """Return the 1-minute load average (other processes inflate the p99 times), or 'n/a'."""
    try:
        return f'{os.getloadavg()[0]:.1f}'
    except OSError:
        return 'n/a'


def _ms(value: float) -> str:
    """Format seconds as milliseconds with two decimals."""
    return f'{value * 1e3:.2f}'


def _agreement(ours: Timing, oracle: Timing) -> tuple[float, float]:
    """
    Compare with the oracle over the calls both solved.

    Returns the median relative cost difference and the largest first-command difference [m/s].
    """
    both = np.isfinite(ours.costs) & np.isfinite(oracle.costs)
    if not both.any():
        return 0.0, 0.0
    relative = (np.abs(ours.costs[both] - oracle.costs[both])
                / np.maximum(np.abs(oracle.costs[both]), 1e-12))
    return float(np.median(relative)), float(np.abs(ours.commands[both]
                                                    - oracle.commands[both]).max())


def _backend_rows(timings: dict[str, Timing], default: str, label: str) -> list[str]:
    """
    Return one table row per backend.

    Times, iterations, fallbacks, ratio to the default backend and agreement with CVXPY.
    """
    rows = []
    reference = np.median(timings[default].plan_s)
    for backend, timing in timings.items():
        relative, command = (_agreement(timing, timings['cvxpy']) if 'cvxpy' in timings
                             else (math.nan, math.nan))
        rows.append(
            f'| {label}{backend} | {_ms(np.median(timing.plan_s))} | '
            f'{_ms(np.percentile(timing.plan_s, 99))} | {_ms(np.median(timing.solver_s))} | '
            f'{np.median(timing.iterations):.0f} | {np.percentile(timing.iterations, 99):.0f} | '
            f'{timing.fallbacks} | {np.median(timing.plan_s) / reference:.2f} | '
            f'{relative:.1e} | {command:.1e} |')
    return rows


_BACKEND_HEADER = ('plan p50 | plan p99 | solver p50 | iter p50 | iter p99 | fallbacks | '
                   'p50 / default | cost rel. diff p50 | command diff max [m/s] |')


def render_report(cfg: BenchConfig, grid: dict[tuple[int, int], dict[str, Timing]],
                  weights: list[dict[str, float | str]], quick: bool,
                  targets: dict[str, Timing] | None = None,
                  loads: dict[str, LoadCheck] | None = None) -> str:
    """Return the Markdown report."""
    default = cfg.backends[0]
    lines = ['# MPC planner benchmark', '',
             f'{"Quick" if quick else "Full"} run, {platform.processor() or platform.machine()}, '
             f'{os.cpu_count()} cores, load average {_load_average()} at the end, '
             f'Python {sys.version.split()[0]}, BLAS single-threaded. '
             f'{cfg.episodes} episode(s) x {cfg.steps} consecutive plan() calls per cell, the '
             'same instances for every backend; M_max = max(10, M). Times in ms; ratios are '
             f"p50 plan() times over the default backend's ({default}); the cost and command "
             'differences are against CVXPY (CLARABEL). The first call of each episode is timed '
             'too (for CVXPY it compiles the DPP problem, which sets its p99).', '',
             '| H | M | backend | ' + _BACKEND_HEADER, '|' + '---|' * 12]
    if not grid:
        lines = lines[:-2]
    for (horizon, obstacles), timing in grid.items():
        lines += _backend_rows(timing, default, f'{horizon} | {obstacles} | ')
    if targets is not None:
        calls = targets[default].plan_s.size
        lines += ['', f'## Target set (H = {cfg.target_horizon}, M = {cfg.target_obstacles})', '',
                  f'{cfg.target_episodes} episodes x {cfg.steps} calls, replayed '
                  f'{cfg.target_repeats} times per backend, {calls} calls pooled.', '',
                  '| backend | ' + _BACKEND_HEADER, '|' + '---|' * 10]
        lines += _backend_rows(targets, default, '')
        p50 = np.median(targets[default].plan_s)
        p99 = np.percentile(targets[default].plan_s, 99)
        checks = [(f'{default} plan() p50 <= {_ms(cfg.target_p50_s)} ms', f'{_ms(p50)} ms',
                   p50 <= cfg.target_p50_s),
                  (f'{default} plan() p99 <= {_ms(cfg.target_p99_s)} ms', f'{_ms(p99)} ms',
                   p99 <= cfg.target_p99_s)]
        if 'cvxpy' in targets:
            ratio = np.median(targets['cvxpy'].plan_s) / p50
            checks += [(f'CVXPY / {default} p50 >= {cfg.target_speedup:.0f}', f'{ratio:.1f}',
                        ratio >= cfg.target_speedup),
                       ('CVXPY plan() p50 < 100 ms (the paper)',
                        f'{_ms(np.median(targets["cvxpy"].plan_s))} ms',
                        np.median(targets['cvxpy'].plan_s) < 0.1)]
        if loads:
            checks.append((f'{default}: the same commands under load',
                           'identical' if loads[default].identical else
                           f'max diff {loads[default].max_command_diff_m_s:.1e} m/s',
                           loads[default].identical))
        lines += ['', f'## Targets (H = {cfg.target_horizon}, M = {cfg.target_obstacles})', '',
                  '| target | measured | result |', '|---|---|---|']
        lines += [f'| {name} | {measured} | {"PASS" if passed else "MISS"} |'
                  for name, measured, passed in checks]
    if loads:
        lines += ['', f'## Under load ({cfg.load_processes} busy processes)', '',
                  'The target set replayed once more per backend while busy processes load the '
                  'machine, against the first idle replay.', '',
                  '| backend | commands | plan p50 loaded | plan p99 loaded | fallbacks loaded |',
                  '|---|---|---|---|---|']
        for backend, check in loads.items():
            verdict = ('bit-identical' if check.identical
                       else f'differ (max {check.max_command_diff_m_s:.1e} m/s)')
            lines.append(f'| {backend} | {verdict} | {_ms(np.median(check.loaded.plan_s))} | '
                         f'{_ms(np.percentile(check.loaded.plan_s, 99))} | '
                         f'{check.loaded.fallbacks} |')
    if weights:
        lines += ['', '## Cost weights (H = 15, 3 crossing obstacles, closed loop)', '',
                  '| variant | arrival [s] | arrived | overshoot [m] | mean command change '
                  '[m/s per step] | min clearance [m] | iterations p50 | fallbacks |',
                  '|---|---|---|---|---|---|---|---|']
        for row in weights:
            lines.append(f'| {row["variant"]} | {row["arrival_s"]:.1f} | {row["arrived"]}/'
                         f'{row["episodes"]} | {row["overshoot_m"]:.2f} | '
                         f'{row["command_change_m_s"]:.3f} | {row["min_clearance_m"]:.2f} | '
                         f'{row["iterations_p50"]:.0f} | {row["fallbacks"]} |')
        lines += ['', 'Arrival: first time within 0.3 m of the goal (mean over the episodes that '
                  'arrived); overshoot: farthest travel past the goal along the route; min '
                  'clearance: smallest UAV-obstacle surface distance (R and R_i taken off, the '
                  'margin delta not).', '']
    return '\n'.join(lines)


def plot_scaling(cfg: BenchConfig, grid: dict[tuple[int, int], dict[str, Timing]],
                 path: Path) -> None:
    """Plot the p50 plan() time against M, one line per H and backend, to ``path``."""
    from koopman_nav.figures import mpc_scaling_figure

    p50_ms = {(horizon, backend): [np.median(grid[horizon, m][backend].plan_s) * 1e3
                                   for m in cfg.obstacle_counts]
              for horizon in cfg.horizons for backend in cfg.backends}
    mpc_scaling_figure(path, cfg.obstacle_counts, cfg.horizons, cfg.backends, p50_ms)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark, print the report and write it with the plot to ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer instances (under a minute)')
    parser.add_argument('--out', type=Path, default=Path('results/mpc'),
                        help='output directory (default results/mpc)')
    parser.add_argument('--targets-only', action='store_true',
                        help='only the target set and the load check (no grid, no weights)')
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    with threadpool_limits(limits=1):
        grid = {} if args.targets_only else run_grid(cfg)
        episodes = target_episodes(cfg)
        targets = run_targets(cfg, episodes)
        loads = load_check(cfg, episodes, targets) if cfg.load_processes else None
        weights = [] if args.targets_only else weight_study(cfg)
    report = render_report(cfg, grid, weights, args.quick, targets, loads)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'report.md').write_text(report, encoding='utf-8')
    if grid:
        plot_scaling(cfg, grid, args.out / 'scaling.png')
    print(report)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
