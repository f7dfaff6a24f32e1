"""
Cycle benchmark: the graph's cycle times and latency, and the evaluator's speed.

``python -m koopman_nav.bench.cycle [--scenario FILE] [--params FILE] [--rate-10hz]
[--evaluator-scenarios NAME...] [--repeats N] [--no-graph] [--no-evaluator] [--json FILE]`` runs

1. the graph: ``python -m koopman_nav.launch --lockstep --summary-json ...`` on the paper
   mission (one process per node), and reads the launcher's summary: every node's cycle p50,
   p99 and max, the end-to-end latency (a scan's stamp to the publication of the command
   planned from it) p50, p95 and max with each node's share, and the stages of every cycle;
2. the headless evaluator (:func:`koopman_nav.evaluate.evaluate`) on the paper mission and on
   crowd_ten, ``--repeats`` times each: its real-time factor (simulated seconds per wall
   second of the loop), the median run's.

It prints each figure next to issue 16's (:data:`ISSUE_CYCLE_MS`, :data:`ISSUE_EVALUATOR_X`)
with the ratio issue / now (above 1: faster now), the target, and the load average, which the
figures depend on. Where the issue's figures come from: docs/design/benchmarks.md, "Cycle
benchmark".

``--rate-10hz``: ts = 0.1 s (10 Hz control, a 20 Hz LiDAR): the parameter file merged with
``config/rate_10hz.yaml`` and the scenario's 10 Hz twin (``<name>_10hz.yaml``), for the graph
and the evaluator alike. Exits 0 when the graph reached the goal without a collision (whatever
the timings: timings are reported, not asserted), 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any

from koopman_nav.launch import DEFAULT_PARAMETERS, DEFAULT_SCENARIO, PACKAGE_ROOT
from koopman_nav.parameters import write_merged_parameters
import numpy as np

SCENARIOS = PACKAGE_ROOT / 'config' / 'scenarios'
RATE_10HZ_OVERLAY = PACKAGE_ROOT / 'config' / 'rate_10hz.yaml'
# Issue 16's table: node -> (p50, p99, max) [ms] (docs/design/benchmarks.md, "Cycle benchmark").
ISSUE_CYCLE_MS = {'perception_module': (12.7, 65.4, 77.6), 'koopman_mpc': (9.2, 40.2, 120.3),
                  'obstacle_tracker': (2.0, 6.8, 8.4), 'simulator': (0.04, 24.2, 33.9)}
ISSUE_EVALUATOR_X = 9.9  # [x real time] the evaluator on denser scenarios
# The targets: node -> (p50, p99) [ms]; the end-to-end p95 [ms]; evaluator scenario -> x.
TARGET_CYCLE_MS = {'perception_module': (5.0, 10.0), 'koopman_mpc': (5.0, 10.0)}
TARGET_LATENCY_P95_MS = 20.0
TARGET_EVALUATOR_X = {'paper_three_movers': 20.0, 'crowd_ten': 10.0}
EVALUATOR_SCENARIOS = ('paper_three_movers', 'crowd_ten')
GRAPH_TIMEOUT_S = 600.0  # [s] wall limit of the graph run
EVALUATOR_REPEATS = 3  # [-] evaluator runs per scenario (the median is reported)


def load_average() -> str:
    """'load 1.23 / 2.34 / 3.45 (1, 5, 15 min) on N cores'."""
    one, five, fifteen = os.getloadavg()
    return f'load {one:.2f} / {five:.2f} / {fifteen:.2f} (1, 5, 15 min) on {os.cpu_count()} cores'


def ratio(before: float | None, now: float | None) -> str:
    """'x2.50' (before / now: above 1 is faster now), or '-' when either is unknown."""
    if before is None or now is None or now <= 0.0:
        return '-'
    return f'x{before / now:.2f}'


def _figure(value: float | None) -> str:
    return '-' if value is None else f'{value:.2f}'


def run_graph(scenario: Path, params: Path, log: Path, timeout_s: float = GRAPH_TIMEOUT_S
              ) -> tuple[int, dict[str, Any] | None]:
    """Run the launcher in lockstep; return (exit status, its --summary-json or None)."""
    summary = log.with_suffix('.json')
    command = [sys.executable, '-m', 'koopman_nav.launch', '--lockstep', '--scenario',
               str(scenario), '--params', str(params), '--summary-json', str(summary)]
    with log.open('w', encoding='utf-8') as out:
        result = subprocess.run(command, stdout=out, stderr=subprocess.STDOUT, cwd=PACKAGE_ROOT,
                                timeout=timeout_s)
    data = json.loads(summary.read_text(encoding='utf-8')) if summary.is_file() else None
    return result.returncode, data


def graph_lines(summary: dict[str, Any]) -> list[str]:
    """Return the graph's figures as lines, each with the issue's and the target."""
    def rounded(value: float | None, digits: int) -> str:
        return '-' if value is None else f'{value:.{digits}f}'

    lines = [f"outcome {summary['outcome']}, time to goal {rounded(summary['time_to_goal_s'], 1)}"
             f" s, collisions {summary['collisions']}, minimum clearance "
             f"{rounded(summary['min_clearance_m'], 3)} m",
             f"{'node':<18} {'p50':>8} {'p99':>8} {'max':>8} | {'issue p50/p99/max':>22} | "
             f"{'ratio p50/p99/max':>22} | target p50/p99"]
    for node, figures in sorted(summary['cycle_ms'].items()):
        now = [figures.get(key) for key in ('p50_ms', 'p99_ms', 'max_ms')]
        issue = ISSUE_CYCLE_MS.get(node)
        target = TARGET_CYCLE_MS.get(node)
        lines.append(
            f'{node:<18} ' + ' '.join(f'{_figure(v):>8}' for v in now) + ' | '
            + (f"{'/'.join(f'{v:g}' for v in issue):>22}" if issue else f"{'-':>22}") + ' | '
            + f"{'/'.join(ratio(b, v) for b, v in zip(issue, now)) if issue else '-':>22}"
            + ' | ' + (f'{target[0]:g} / {target[1]:g} ms: '
                       + ('met' if now[0] <= target[0] and now[1] <= target[1] else 'missed')
                       if target and None not in now[:2] else '-'))
    for node, cpu in summary.get('cycle_cpu_ms', {}).items():
        target = TARGET_CYCLE_MS.get(node)
        lines.append(f"  cycle CPU time {node}: p50 {cpu['p50_ms']:.2f}, p99 {cpu['p99_ms']:.2f},"
                     f" max {cpu['max_ms']:.2f} ms" + (
                         f' (target {target[0]:g} / {target[1]:g} ms: '
                         + ('met' if cpu['p50_ms'] <= target[0] and cpu['p99_ms'] <= target[1]
                            else 'missed') + ')' if target else ''))
    latency = summary.get('latency_ms')
    if latency and latency.get('count'):
        p95 = latency['p95_ms']
        lines.append(f"end-to-end (scan stamp -> /cmd_vel): p50 {latency['p50_ms']:.2f}, p95 "
                     f"{p95:.2f}, max {latency['max_ms']:.2f} ms over {latency['count']:.0f} "
                     f'scans | issue: not measured | target p95 <= {TARGET_LATENCY_P95_MS:g} ms: '
                     + ('met' if p95 <= TARGET_LATENCY_P95_MS else 'missed'))
    else:
        lines.append('end-to-end latency: not measured (no latency in the summary)')
    for node, share in summary.get('latency_share_ms', {}).items():
        lines.append(f"  share {node}: p50 {share['p50_ms']:.2f}, p95 {share['p95_ms']:.2f}, "
                     f"max {share['max_ms']:.2f} ms")
    for node, stages in summary.get('stage_ms', {}).items():
        if stages:
            lines.append(f'  stages {node} (p50 / p99 ms): ' + ', '.join(
                f"{stage} {figures['p50_ms']:.2f} / {figures['p99_ms']:.2f}"
                for stage, figures in stages.items()))
    return lines


def run_evaluator(scenario: Path, params: Path) -> dict[str, Any]:
    """Return the evaluator's metrics on ``scenario`` with the parameter file ``params``."""
    from koopman_nav.evaluate import evaluate, load_configs
    from koopman_nav.sim import load_scenario

    configs = load_configs(params)
    return evaluate(load_scenario(scenario, lidar_defaults=configs.lidar),
                    configs=configs).metrics


def evaluator_line(name: str, metrics: dict[str, Any], factors: list[float] | None = None
                   ) -> str:
    """
    Return one scenario's real-time factor line, with the issue's and the target.

    The factor is the median of ``factors`` (the repeats) when given.
    """
    factor = float(np.median(factors)) if factors else metrics['real_time_factor']
    # The issue's factors are for the missions at their own 5 Hz; a 10 Hz twin runs twice the
    # control steps per simulated second, and its budget is the cycle's (item 4), shown as the
    # wall time per step.
    target = TARGET_EVALUATOR_X.get(name)
    no_target = ("no target at 10 Hz (the targets are the 5 Hz missions'; per step "
                 f"{1e3 * metrics['wall_s'] / max(metrics['steps'], 1):.2f} ms)"
                 if name.endswith('_10hz') else 'no target')
    latency = metrics['latency_ms']
    runs = (f'median of {len(factors)} runs: ' + ', '.join(f'{f:.1f}' for f in factors) + '; '
            if factors and len(factors) > 1 else '')
    return (f"evaluator {name}: {factor:.1f}x real time ({runs}{metrics['steps']} steps in "
            f"{metrics['wall_s']:.2f} s; goal {metrics['reached_goal']}, collisions "
            f"{metrics['collisions']}) | issue {ISSUE_EVALUATOR_X:g}x: ratio "
            f'x{factor / ISSUE_EVALUATOR_X:.2f} | '
            + (f'target {target:g}x: ' + ('met' if factor >= target else 'missed')
               if target else no_target)
            + f" | latency p50 {latency['p50']:.2f}, p95 {latency['p95']:.2f}, max "
              f"{latency['max']:.2f} ms")


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return 0 when the graph reached the goal without a collision."""
    parser = argparse.ArgumentParser(prog='python -m koopman_nav.bench.cycle',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--scenario', default=str(DEFAULT_SCENARIO),
                        help='scenario of the graph (default: the paper mission)')
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS),
                        help='parameter file (default: %(default)s)')
    parser.add_argument('--rate-10hz', action='store_true',
                        help='ts = 0.1 s: config/rate_10hz.yaml over the parameters, the '
                             "scenarios' _10hz twins")
    parser.add_argument('--evaluator-scenarios', nargs='*', default=list(EVALUATOR_SCENARIOS),
                        metavar='NAME', help='scenarios of config/scenarios/ for the evaluator')
    parser.add_argument('--repeats', type=int, default=EVALUATOR_REPEATS, metavar='N',
                        help='evaluator runs per scenario, the median reported (default: '
                             '%(default)s)')
    parser.add_argument('--no-graph', action='store_true', help='skip the graph run')
    parser.add_argument('--no-evaluator', action='store_true', help='skip the evaluator runs')
    parser.add_argument('--json', metavar='FILE', help='also write every figure as JSON')
    args = parser.parse_args(argv)
    report: dict[str, Any] = {'load_before': os.getloadavg()}
    with tempfile.TemporaryDirectory(prefix='koopman_nav_cycle_') as work:
        work = Path(work)
        params = Path(args.params).resolve()
        scenario = Path(args.scenario).resolve()
        names = list(args.evaluator_scenarios)
        if args.rate_10hz:
            params = write_merged_parameters(work / 'params_10hz.yaml', params,
                                             RATE_10HZ_OVERLAY)
            if not scenario.stem.endswith('_10hz'):
                scenario = scenario.with_name(scenario.stem + '_10hz.yaml')
            names = [n if n.endswith('_10hz') else n + '_10hz' for n in names]
            names = [n for n in names if (SCENARIOS / f'{n}.yaml').is_file()]
        print(f'[cycle] {load_average()}', flush=True)
        status = 0
        if not args.no_graph:
            print(f'[cycle] the graph: {scenario.name} in lockstep, parameters {params.name}',
                  flush=True)
            start = time.monotonic()
            code, summary = run_graph(scenario, params, work / 'graph.log')
            report['graph'] = summary
            print(f'[cycle] graph done in {time.monotonic() - start:.0f} s (exit status {code});'
                  f' {load_average()}', flush=True)
            if summary is None:
                print('[cycle] no summary: the launcher log follows', flush=True)
                print((work / 'graph.log').read_text(encoding='utf-8')[-4000:])
                status = 1
            else:
                for line in graph_lines(summary):
                    print(f'[cycle] {line}', flush=True)
                status = 0 if code == 0 else 1
        if not args.no_evaluator:
            report['evaluator'] = {}
            for name in names:
                runs = [run_evaluator(SCENARIOS / f'{name}.yaml', params)
                        for _ in range(max(1, args.repeats))]
                factors = [m['real_time_factor'] for m in runs]
                metrics = runs[int(np.argsort(factors)[len(factors) // 2])]  # the median run
                report['evaluator'][name] = {**metrics, 'real_time_factors': factors}
                print(f'[cycle] {evaluator_line(name, metrics, factors)}; {load_average()}',
                      flush=True)
    report['load_after'] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
    return status


if __name__ == '__main__':
    sys.exit(main())
