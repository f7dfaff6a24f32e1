"""
Closed-loop predictor ablation: whether the Koopman predictor makes the missions safer.

``python -m koopman_nav.bench.closed_loop [--quick] [--seeds N] [--scenarios FILE ...]
[--predictors NAME ...] [--jobs J] [--json FILE] [--no-time-budget]`` flies every scenario with
every predictor and every seed 0..N-1 through :func:`koopman_nav.evaluate.evaluate` (the
parameters of ``config/koopman_nav.yaml``) and prints a Markdown table per scenario and
predictor, then the totals per predictor. A scenario and seed give every predictor the same
obstacle motion, LiDAR noise and wind, so the rows of a scenario differ only by the predictor.

Columns, over the seeds: success (goal reached, no collision), collision runs, under margin
(``min_clearance_m`` below ``mpc.safety_margin_m``), clearance mean / min, time to goal p50,
RMSE (mean ``prediction_rmse_m``), Koopman share (for 'koopman': the predictions the Koopman
model made, not its constant-velocity fallback), lowest z of the UAV centre [m], MPC fallbacks,
real-time factor p50. ``--quick`` flies one seed of :data:`QUICK_SCENARIOS`; ``--jobs 2`` runs
two processes (each run single-threaded). ``--no-time-budget`` lifts the solver's wall-clock
budget so that the outcomes depend on the seeds only.

Why this benchmark, the columns in full and how reproducible it is: docs/design/benchmarks.md,
"Closed-loop ablation".
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from itertools import repeat
import json
import math
from pathlib import Path
import platform
import statistics
import sys
import time
from typing import Any

from koopman_nav.evaluate import evaluate, load_configs, LoopConfigs
from koopman_nav.sim import load_scenario
from threadpoolctl import threadpool_limits

SCENARIO_DIR = Path(__file__).resolve().parents[2] / 'config' / 'scenarios'
PREDICTORS = ('koopman', 'constant_velocity', 'static')
DEFAULT_SEEDS = 5  # [-] seeds 0..N-1 of a full run
QUICK_SEEDS = 1  # [-] seeds of --quick
# --quick: two short single-obstacle missions (about 10 s of flight each).
QUICK_SCENARIOS = ('single_circle.yaml', 'head_on.yaml')
MAX_JOBS = 2  # [-] the machine has two shared cores
# [s] the solver time budget of --no-time-budget: only the iteration budget (mpc.max_iter) can
# end a solve (docs/design/benchmarks.md, "Closed-loop ablation").
UNBOUNDED_TIME_LIMIT_S = 10.0
# Digits of the printed figures: metres and seconds to the centimetre / tenth.
CLEARANCE_DIGITS = 2
TIME_DIGITS = 1
RMSE_DIGITS = 2
REALTIME_DIGITS = 0
PERCENT = 100.0
EXIT_INVALID = 2  # exit status of a scenario file that does not load (as the evaluator's)


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run: the scenario file, the predictor and the world's seed."""

    scenario: str
    predictor: str
    seed: int


@dataclass(frozen=True)
class RunResult:
    """
    The evaluator's metrics of one run, plus the scenario's name and the Koopman share.

    ``koopman_share`` is the fraction of the predictions made by the Koopman model (None for
    the other predictors, and when nothing was predicted); ``min_altitude_m`` the lowest z of
    the UAV centre [m]; ``margin_m`` the planner's safety margin delta [m].
    """

    spec: RunSpec
    scenario_name: str
    metrics: dict[str, Any]
    koopman_share: float | None
    min_altitude_m: float
    margin_m: float
    ts_s: float  # [s] the scenario's control period (steps x ts = simulated time)

    @property
    def success(self) -> bool:
        """Reached the goal with no collision."""
        return bool(self.metrics['reached_goal']) and self.metrics['collisions'] == 0

    @property
    def under_margin(self) -> bool:
        """Whether the minimum clearance fell below the planner's safety margin."""
        clearance = self.metrics['min_clearance_m']
        return clearance is not None and clearance < self.margin_m


@dataclass(frozen=True)
class Summary:
    """The aggregate of the runs of one scenario and predictor (see the module docstring)."""

    scenario: str
    predictor: str
    runs: int
    successes: int
    collision_runs: int
    under_margin_runs: int
    clearance_mean_m: float | None
    clearance_min_m: float | None
    time_to_goal_p50_s: float | None
    rmse_mean_m: float | None
    koopman_share: float | None
    altitude_min_m: float
    fallbacks: int
    realtime_factor_p50: float | None = None  # simulated s per wall-clock s of the loop

    @property
    def success_rate(self) -> float:
        """Successes over runs, in [0, 1]."""
        return self.successes / self.runs if self.runs else 0.0


def koopman_share(predictions_per_period: Iterable[Iterable[Any]]) -> float | None:
    """
    Return the fraction of a run's predictions that the Koopman model made.

    Those are the predictions whose ``fallback_reason`` is None, over every period of the run;
    None when nothing was predicted.
    """
    total = used = 0
    for predictions in predictions_per_period:
        for prediction in predictions:
            total += 1
            used += prediction.fallback_reason is None
    return used / total if total else None


def run_one(spec: RunSpec, configs: LoopConfigs | None = None) -> RunResult:
    """Fly one run with BLAS single-threaded (the configs default to the nodes' file)."""
    with threadpool_limits(limits=1):
        evaluation = evaluate(spec.scenario, seed=spec.seed, predictor=spec.predictor,
                              configs=configs or load_configs())
    share = (koopman_share(evaluation.log.predictions) if spec.predictor == 'koopman'
             else None)
    lowest = float(min(position[2] for position in evaluation.log.positions))
    return RunResult(spec, evaluation.scenario.name, evaluation.metrics, share, lowest,
                     evaluation.configs.mpc.safety_margin_m, evaluation.scenario.ts)


def bench_configs(time_budget: bool = True) -> LoopConfigs:
    """
    Return the nodes' parameters (``config/koopman_nav.yaml``).

    Without ``time_budget`` the solver's wall-clock budget is lifted to
    :data:`UNBOUNDED_TIME_LIMIT_S`.
    """
    configs = load_configs()
    if time_budget:
        return configs
    return replace(configs, mpc=replace(configs.mpc, time_limit_s=UNBOUNDED_TIME_LIMIT_S))


def run_all(specs: Sequence[RunSpec], jobs: int = 1,
            log: Callable[[str], None] = lambda message: None,
            configs: LoopConfigs | None = None) -> list[RunResult]:
    """
    Fly every run, in ``jobs`` processes (1: in this one); return the results in spec order.

    ``configs`` defaults to the nodes' parameters.
    """
    configs = configs or load_configs()
    results: list[RunResult] = []

    def _logged(result: RunResult) -> None:
        results.append(result)
        metrics = result.metrics
        log(f'[{len(results)}/{len(specs)}] {result.scenario_name} {result.spec.predictor} '
            f'seed {result.spec.seed}: goal {metrics["reached_goal"]}, collisions '
            f'{metrics["collisions"]}, clearance {_fmt(metrics["min_clearance_m"], 3)} m, '
            f'{metrics["wall_s"]:.1f} s')

    if jobs <= 1:
        for spec in specs:
            _logged(run_one(spec, configs))
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, MAX_JOBS)) as pool:
            for result in pool.map(run_one, specs, repeat(configs)):
                _logged(result)
    return results


def summarize(results: Sequence[RunResult]) -> list[Summary]:
    """Return one :class:`Summary` per (scenario, predictor), in the order they first appear."""
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for result in results:
        groups.setdefault((result.scenario_name, result.spec.predictor), []).append(result)
    return [_summary(scenario, predictor, runs) for (scenario, predictor), runs in
            groups.items()]


def totals(results: Sequence[RunResult]) -> list[Summary]:
    """Return one :class:`Summary` per predictor over every scenario (scenario 'all')."""
    groups: dict[str, list[RunResult]] = {}
    for result in results:
        groups.setdefault(result.spec.predictor, []).append(result)
    return [_summary('all', predictor, runs) for predictor, runs in groups.items()]


def _summary(scenario: str, predictor: str, runs: Sequence[RunResult]) -> Summary:
    clearances = [r.metrics['min_clearance_m'] for r in runs
                  if r.metrics['min_clearance_m'] is not None]
    arrivals = [r.metrics['time_to_goal_s'] for r in runs if r.metrics['reached_goal']]
    rmses = [r.metrics['prediction_rmse_m'] for r in runs
             if r.metrics['prediction_rmse_m'] is not None]
    shares = [r.koopman_share for r in runs if r.koopman_share is not None]
    # The evaluator's speed, measured, not asserted.
    factors = [r.metrics['steps'] * r.ts_s / r.metrics['wall_s'] for r in runs
               if r.metrics['wall_s'] > 0]
    return Summary(
        scenario=scenario, predictor=predictor, runs=len(runs),
        successes=sum(r.success for r in runs),
        collision_runs=sum(r.metrics['collisions'] > 0 for r in runs),
        under_margin_runs=sum(r.under_margin for r in runs),
        clearance_mean_m=statistics.fmean(clearances) if clearances else None,
        clearance_min_m=min(clearances) if clearances else None,
        time_to_goal_p50_s=statistics.median(arrivals) if arrivals else None,
        rmse_mean_m=statistics.fmean(rmses) if rmses else None,
        koopman_share=statistics.fmean(shares) if shares else None,
        altitude_min_m=min(r.min_altitude_m for r in runs),
        fallbacks=sum(r.metrics['fallbacks'] for r in runs),
        realtime_factor_p50=statistics.median(factors) if factors else None)


def _fmt(value: float | None, digits: int) -> str:
    return '-' if value is None or not math.isfinite(value) else f'{value:.{digits}f}'


HEADER = ('| scenario | predictor | runs | success | collision runs | under margin | '
          'clearance mean [m] | clearance min [m] | time to goal p50 [s] | RMSE [m] | '
          'Koopman share | lowest z [m] | MPC fallbacks | x real time p50 |')


def render_table(summaries: Sequence[Summary]) -> str:
    """Return the Markdown table of ``summaries``, one row each."""
    lines = [HEADER, '|' + '---|' * HEADER.count(' | ') + '---|']
    for s in summaries:
        share = '-' if s.koopman_share is None else f'{s.koopman_share * PERCENT:.0f} %'
        lines.append(
            f'| {s.scenario} | {s.predictor} | {s.runs} | {s.success_rate:.2f} '
            f'({s.successes}/{s.runs}) | {s.collision_runs} | {s.under_margin_runs} | '
            f'{_fmt(s.clearance_mean_m, CLEARANCE_DIGITS)} | '
            f'{_fmt(s.clearance_min_m, CLEARANCE_DIGITS)} | '
            f'{_fmt(s.time_to_goal_p50_s, TIME_DIGITS)} | {_fmt(s.rmse_mean_m, RMSE_DIGITS)} | '
            f'{share} | {_fmt(s.altitude_min_m, CLEARANCE_DIGITS)} | {s.fallbacks} | '
            f'{_fmt(s.realtime_factor_p50, REALTIME_DIGITS)} |')
    return '\n'.join(lines)


def render_report(results: Sequence[RunResult], seeds: int, wall_s: float, jobs: int,
                  time_limit_s: float | None = None) -> str:
    """
    Return the Markdown report: the per-scenario table, the totals and how it was run.

    ``time_limit_s`` is the solver budget used, None when not said.
    """
    machine = platform.processor() or platform.machine()
    budget = '' if time_limit_s is None else f', solver time budget {time_limit_s:g} s'
    return '\n'.join([
        '# Closed-loop predictor ablation', '',
        f'Seeds 0..{seeds - 1} per scenario and predictor; {machine}, Python '
        f'{sys.version.split()[0]}, {jobs} process(es), BLAS single-threaded{budget}; wall '
        f'time {wall_s:.1f} s.', '',
        render_table(summarize(results)), '', '## Totals', '',
        render_table(totals(results)), ''])


def make_specs(scenarios: Sequence[str | Path], predictors: Sequence[str], seeds: int
               ) -> list[RunSpec]:
    """Return every scenario x predictor x seed 0..seeds-1 (scenario-major)."""
    return [RunSpec(str(scenario), predictor, seed) for scenario in scenarios
            for predictor in predictors for seed in range(seeds)]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ablation and print the report (and write the runs as JSON with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help=f'{QUICK_SEEDS} seed of {", ".join(QUICK_SCENARIOS)}')
    parser.add_argument('--seeds', type=int, default=None,
                        help=f'seeds 0..N-1 (default {DEFAULT_SEEDS}, --quick {QUICK_SEEDS})')
    parser.add_argument('--scenarios', nargs='+', type=Path, default=None,
                        help='scenario files (default: every config/scenarios/*.yaml)')
    parser.add_argument('--predictors', nargs='+', default=list(PREDICTORS),
                        choices=('koopman', 'gp', 'constant_velocity', 'static'))
    parser.add_argument('--jobs', type=int, default=1, choices=range(1, MAX_JOBS + 1),
                        help='worker processes (default 1; the cores are shared)')
    parser.add_argument('--no-time-budget', action='store_true',
                        help='lift the solver wall-clock budget (outcomes depend on the seeds '
                        'only)')
    parser.add_argument('--json', type=Path, default=None,
                        help='write every run and the summaries to this file')
    args = parser.parse_args(argv)
    seeds = args.seeds if args.seeds is not None else (
        QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    if seeds < 1:
        parser.error('--seeds: expected at least 1')
    if args.scenarios is not None:
        scenarios = list(args.scenarios)
    elif args.quick:
        scenarios = [SCENARIO_DIR / name for name in QUICK_SCENARIOS]
    else:
        scenarios = sorted(SCENARIO_DIR.glob('*.yaml'))
    for scenario in scenarios:
        try:
            load_scenario(scenario)
        except (OSError, ValueError) as error:
            print(error, file=sys.stderr)
            return EXIT_INVALID
    specs = make_specs(scenarios, args.predictors, seeds)
    configs = bench_configs(time_budget=not args.no_time_budget)
    started = time.perf_counter()
    results = run_all(specs, args.jobs,
                      log=lambda message: print(message, file=sys.stderr, flush=True),
                      configs=configs)
    wall_s = time.perf_counter() - started
    print(render_report(results, seeds, wall_s, args.jobs, configs.mpc.time_limit_s))
    if args.json is not None:
        document = {'seeds': seeds, 'wall_s': wall_s,
                    'solver_time_limit_s': configs.mpc.time_limit_s,
                    'runs': [{**asdict(r.spec), 'scenario_name': r.scenario_name,
                              'success': r.success, 'koopman_share': r.koopman_share,
                              'min_altitude_m': r.min_altitude_m, 'margin_m': r.margin_m,
                              **r.metrics} for r in results],
                    'summaries': [{**asdict(s), 'success_rate': s.success_rate}
                                  for s in summarize(results) + totals(results)]}
        args.json.write_text(json.dumps(document, indent=1), encoding='utf-8')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
