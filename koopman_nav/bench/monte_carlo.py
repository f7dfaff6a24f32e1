"""
Monte Carlo benchmark: many random hard missions, every failure attributed.

``python -m koopman_nav.bench.monte_carlo --count N --seed S [--jobs J] [--predictors ...]
[--faults PRESET] [--out DIR] [--dask-scheduler ADDRESS] [--solver-budget] [--no-references]``

Mission i of seed S (:func:`generate_mission`, ranges in ``config/monte_carlo.yaml``) is flown
by :func:`koopman_nav.evaluate.evaluate` with each predictor and with the two references that
attribute the failures, ``oracle`` and ``oracle_truth``. Every run executes in its own forked
process (:func:`run_isolated`: a crash or a hang is recorded and the benchmark goes on), locally
(``--jobs``) or on a Dask cluster, with the same results either way. Output in ``--out``:
``runs.jsonl``, ``missions.jsonl``, ``summary.md`` (the table, also printed) and the plots
``success_vs_movers.png``, ``success_vs_speed.png``, ``clearance_hist.png``.

The missions, the references, the attribution categories and why: docs/monte_carlo.md.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import as_completed, ThreadPoolExecutor
from dataclasses import dataclass, replace
import json
import multiprocessing
from pathlib import Path
import statistics
import sys
import time
import traceback
from typing import Any

from koopman_nav.bench.missions import (DEFAULT_CONFIG, generate_mission, GeneratorConfig,
                                        mission_features, read_bench_config, REPO_ROOT,
                                        RunnerConfig)
from koopman_nav.bench.monte_carlo_summary import (attribute, ORACLE_TRUTH, render_age_table,
                                                   render_report, render_table, run_clearances,
                                                   speed_groups, success_rates, summarize)
from koopman_nav.evaluate import (check_compatible, check_output_dir, evaluate, Evaluation,
                                  EVALUATOR_PREDICTORS, load_configs, LoopConfigs, MATCH_GATE_M,
                                  non_negative_seed, ORACLE, read_configs)
from koopman_nav.sim import Scenario
from koopman_nav.sim.faults import FAULT_PRESETS, FaultSpec
import numpy as np

__all__ = ['attribute', 'generate_mission', 'GeneratorConfig', 'main', 'mission_features',
           'read_bench_config', 'run_benchmark', 'run_isolated', 'RunnerConfig', 'Task']
DEFAULT_PARAMETERS = REPO_ROOT / 'config' / 'koopman_nav.yaml'
DEFAULT_PREDICTORS = ('koopman', 'constant_velocity', 'static')
# The variants a run can be: a predictor with LiDAR perception, or the oracle on truth.
VARIANTS = (*EVALUATOR_PREDICTORS, ORACLE_TRUTH)
REFERENCES = (ORACLE, ORACLE_TRUTH)
# Run statuses: it ran ('ok'), raised ('crashed'), or passed the wall-clock limit ('hung').
STATUSES = ('ok', 'crashed', 'hung')
EXIT_INVALID = 2
PREDICTION_WINDOW_S = 1.0  # [s] predictions before a collision that attribute it
SPEED_BINS_M_S = (0.3, 0.9, 1.4, 2.0)  # [m/s] bins of the fastest mover's speed
PROGRESS_FRACTION = 0.05  # [-] non-tty progress: a line every this fraction of the runs
JOIN_GRACE_S = 5.0  # [s] wait for a killed worker process to go
MAX_LOCAL_JOBS = 64  # [-] sanity bound of --jobs


# --- one run ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """
    One run: mission ``index`` (its scenario ``document``) flown as a ``variant``.

    ``variant``: a predictor, or :data:`ORACLE_TRUTH`; ``params``: the parameter file;
    ``solver_time_limit_s``: the solver budget [s] (None: the file's); ``timeout_s``: the hang
    limit [s].
    """

    index: int
    document: dict[str, Any]
    variant: str
    params: str = str(DEFAULT_PARAMETERS)
    solver_time_limit_s: float | None = None
    timeout_s: float = RunnerConfig().mission_timeout_s


# The outcome fields of a run: what must not depend on the machine (wall times are left out).
OUTCOME_KEYS = ('status', 'reached_goal', 'time_to_goal_s', 'collisions', 'ground_collisions',
                'min_clearance_m', 'path_length_m', 'prediction_rmse_m', 'fallbacks', 'steps',
                'failure')

_CONFIG_CACHE: dict[tuple[str, float | None], LoopConfigs] = {}


def _configs(params: str, solver_time_limit_s: float | None) -> LoopConfigs:
    key = (params, solver_time_limit_s)
    if key not in _CONFIG_CACHE:
        configs = load_configs(params)
        if solver_time_limit_s is not None:
            configs = replace(configs, mpc=replace(configs.mpc,
                                                   time_limit_s=solver_time_limit_s))
        _CONFIG_CACHE[key] = configs
    return _CONFIG_CACHE[key]


def run_task(task: Task) -> dict[str, Any]:
    """Fly one run in this process (BLAS single-threaded) and return its record."""
    from threadpoolctl import threadpool_limits

    configs = _configs(task.params, task.solver_time_limit_s)
    scenario = Scenario.from_dict(task.document, lidar_defaults=configs.lidar)
    truth = task.variant == ORACLE_TRUTH
    with threadpool_limits(limits=1):
        evaluation = evaluate(scenario, predictor=ORACLE if truth else task.variant,
                              configs=configs, perception='truth' if truth else 'lidar')
    metrics = evaluation.metrics
    record = {'index': task.index, 'variant': task.variant, 'status': 'ok',
              **{key: metrics[key] for key in OUTCOME_KEYS if key in metrics},
              'wall_s': metrics['wall_s'], 'mpc_solve_ms': metrics['mpc_solve_ms'],
              'prediction_by_age': metrics.get('prediction_by_age')}
    record['success'] = bool(metrics['reached_goal']) and metrics['collisions'] == 0
    record['failure'] = None if record['success'] else failure_detail(evaluation)
    return record


def failure_detail(evaluation: Evaluation) -> dict[str, Any]:
    """
    Return what a failed run tells the attribution (docs/monte_carlo.md).

    The kind ('collision', 'ground' or 'timeout'), the obstacle hit, and the prediction error
    of that obstacle for the collision instant.
    """
    log, metrics = evaluation.log, evaluation.metrics
    if metrics['collisions'] == 0:
        return {'kind': 'timeout'}
    clearances = np.asarray(log.clearances)
    ground = metrics['ground_collisions'] > 0
    hit = [k for k in range(clearances.shape[0]) if clearances.shape[1]
           and clearances[k].min() < 0.0]
    if ground and not hit:
        return {'kind': 'ground'}
    k_hit = hit[0]
    obstacle = int(np.argmin(clearances[k_hit]))
    truth = np.asarray(log.truth_centres)
    ts = evaluation.scenario.ts
    window = max(1, int(round(PREDICTION_WINDOW_S / ts)))
    errors = []
    for k in range(max(0, k_hit - window), k_hit):
        for prediction in log.predictions[k]:
            gaps = np.linalg.norm(truth[k] - prediction.positions[0], axis=1)
            step = k_hit - k
            if int(np.argmin(gaps)) != obstacle or gaps[obstacle] > MATCH_GATE_M or (
                    step >= prediction.positions.shape[0]):
                continue
            centre_error = float(np.linalg.norm(prediction.positions[step]
                                                - truth[k_hit, obstacle]))
            radius_error = max(0.0, float(log.truth_radii[obstacle]) - prediction.radius)
            errors.append(centre_error + radius_error)
            break
    return {'kind': 'collision', 'obstacle': obstacle, 'time_s': round(k_hit * ts, 6),
            'tracked': bool(errors),
            'prediction_error_m': statistics.median(errors) if errors else None,
            'margin_m': evaluation.configs.mpc.safety_margin_m}


def _child(task: Task, connection: Any) -> None:
    try:
        connection.send(run_task(task))
    except BaseException as error:  # the parent records it: a crash must not stop the run
        connection.send({'index': task.index, 'variant': task.variant, 'status': 'crashed',
                         'error': f'{type(error).__name__}: {error}',
                         'traceback': traceback.format_exc(limit=8)})
    finally:
        connection.close()


def run_isolated(task: Task) -> dict[str, Any]:
    """
    Run :func:`run_task` in a forked process and return its record.

    A crash (an exception, or the process dying) is recorded as 'crashed', a run past
    ``task.timeout_s`` is killed and recorded as 'hung'.
    """
    context = multiprocessing.get_context('fork')
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_child, args=(task, sender), daemon=True)
    process.start()
    sender.close()
    record = None
    if receiver.poll(task.timeout_s):
        try:
            record = receiver.recv()
        except EOFError:
            record = None
        status = 'crashed'
    else:
        status = 'hung'
    receiver.close()
    if process.is_alive() and record is None:
        process.kill()
    process.join(JOIN_GRACE_S)
    if process.is_alive():  # sent its record but does not exit: do not leave it behind
        process.kill()
        process.join()
    if record is None:
        record = {'index': task.index, 'variant': task.variant, 'status': status,
                  'error': (f'no result within {task.timeout_s:g} s' if status == 'hung' else
                            f'worker process died (exit code {process.exitcode})')}
    return _failed_fields(record)


def _failed_fields(record: dict[str, Any]) -> dict[str, Any]:
    """Give a crashed or hung record the outcome fields of a failure, so tables count it."""
    if record.get('status') == 'ok':
        return record
    return {**dict.fromkeys(OUTCOME_KEYS), 'success': False, 'reached_goal': False,
            **record, 'failure': {'kind': record['status']}}


# --- running many ----------------------------------------------------------------------------

def make_tasks(documents: Sequence[Mapping[str, Any]], variants: Sequence[str],
               params: str, solver_time_limit_s: float | None, timeout_s: float
               ) -> list[Task]:
    """Return every mission x variant, mission-major."""
    return [Task(index, dict(document), variant, params, solver_time_limit_s, timeout_s)
            for index, document in enumerate(documents) for variant in variants]


def run_local(tasks: Sequence[Task], jobs: int,
              on_result: Callable[[dict[str, Any]], None]) -> None:
    """Run ``tasks`` with at most ``jobs`` forked processes at once."""
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_isolated, task) for task in tasks]
        for future in as_completed(futures):
            on_result(future.result())


def run_dask(tasks: Sequence[Task], address: Any,
             on_result: Callable[[dict[str, Any]], None]) -> None:
    """
    Run ``tasks`` on the Dask distributed scheduler at ``address`` (or a Client / cluster).

    Each task is :func:`run_isolated`, as locally, so the results are the same.
    """
    from dask.distributed import as_completed as dask_completed
    from dask.distributed import Client

    client = address if isinstance(address, Client) else Client(address)
    try:
        futures = client.map(run_isolated, list(tasks), pure=False)
        owner = {future.key: task for future, task in zip(futures, tasks)}
        for future in dask_completed(futures):
            try:
                record = future.result()
            except Exception as error:  # the worker died under the task
                task = owner[future.key]
                record = _failed_fields({'index': task.index, 'variant': task.variant,
                                         'status': 'crashed',
                                         'error': f'{type(error).__name__}: {error}'})
            on_result(record)
    finally:
        if client is not address:
            client.close()


class Progress:
    """A progress line on stderr: done/total, failures, elapsed and remaining wall time."""

    def __init__(self, total: int, stream: Any = sys.stderr) -> None:
        self.total, self.done, self.failed = total, 0, 0
        self.stream = stream
        self.started = time.perf_counter()
        self._tty = bool(getattr(stream, 'isatty', lambda: False)())
        self._every = max(1, int(total * PROGRESS_FRACTION))

    def update(self, record: Mapping[str, Any]) -> None:
        """Count one finished run and show the line (every run on a terminal)."""
        self.done += 1
        self.failed += not record.get('success')
        elapsed = time.perf_counter() - self.started
        remaining = elapsed / self.done * (self.total - self.done)
        line = (f'[{self.done}/{self.total}] {self.failed} failed, {elapsed:.0f} s elapsed, '
                f'~{remaining:.0f} s left')
        if self._tty:
            end = '\n' if self.done == self.total else ''
            print(f'\r{line}', end=end, file=self.stream, flush=True)
        elif self.done % self._every == 0 or self.done == self.total:
            print(line, file=self.stream, flush=True)


def write_plots(missions: Sequence[Mapping[str, Any]], variants: Sequence[str],
                directory: Path) -> list[Path]:
    """
    Plot the success rates and the clearance histogram per variant (PNGs in ``directory``).

    Success rate against mover count and against the fastest mover's speed
    (:data:`SPEED_BINS_M_S`), and the histogram of the runs' minimum clearance.
    """
    from koopman_nav.figures import clearance_histogram, success_rate_figure

    counts = sorted({m['features']['movers'] for m in missions})
    movers = [[m for m in missions if m['features']['movers'] == x] for x in counts]
    edges = SPEED_BINS_M_S
    bins = list(range(len(edges) - 1))
    return [
        success_rate_figure(directory / 'success_vs_movers.png', counts,
                            success_rates(movers, variants), 'movers per mission'),
        success_rate_figure(directory / 'success_vs_speed.png', bins,
                            success_rates(speed_groups(missions, edges), variants),
                            'fastest mover [m/s]',
                            [f'{edges[i]:.1f}-{edges[i + 1]:.1f}' for i in bins]),
        clearance_histogram(directory / 'clearance_hist.png', run_clearances(missions, variants))]


# --- the benchmark ---------------------------------------------------------------------------

def run_benchmark(count: int, seed: int, variants: Sequence[str], jobs: int = 1,
                  faults: FaultSpec | None = None, out: Path | None = None,
                  dask_scheduler: Any = None, params: str = str(DEFAULT_PARAMETERS),
                  solver_budget: bool = False, config_path: str | Path = DEFAULT_CONFIG,
                  progress: bool = True) -> list[dict[str, Any]]:
    """
    Generate ``count`` missions of ``seed`` and fly every variant on each.

    Returns one mapping per mission (``index``, ``scenario``, ``features``, ``runs`` {variant:
    record}, ``attribution`` {variant: category}); writes the outputs into ``out`` when given.
    """
    generator, runner = read_bench_config(config_path)
    documents = [generate_mission(seed, index, generator, faults) for index in range(count)]
    limit = None if solver_budget else runner.solver_time_limit_s
    tasks = make_tasks(documents, variants, params, limit, runner.mission_timeout_s)
    records: dict[tuple[int, str], dict[str, Any]] = {}
    meter = Progress(len(tasks)) if progress else None
    stream = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        stream = open(out / 'runs.jsonl', 'w', encoding='utf-8')

    def on_result(record: dict[str, Any]) -> None:
        records[(record['index'], record['variant'])] = record
        if stream is not None:
            stream.write(json.dumps(record) + '\n')
            stream.flush()
        if meter is not None:
            meter.update(record)

    started = time.perf_counter()
    try:
        if dask_scheduler is not None:
            run_dask(tasks, dask_scheduler, on_result)
        else:
            run_local(tasks, jobs, on_result)
    finally:
        if stream is not None:
            stream.close()
    wall_s = time.perf_counter() - started
    missions = []
    for index, document in enumerate(documents):
        runs = {variant: records[(index, variant)] for variant in variants}
        missions.append({'index': index, 'seed': seed, 'scenario': document,
                         'features': mission_features(document), 'runs': runs,
                         'attribution': {v: attribute(runs, v) for v in variants}})
    if out is not None:
        with open(out / 'missions.jsonl', 'w', encoding='utf-8') as handle:
            for mission in missions:
                handle.write(json.dumps(mission) + '\n')
        report = render_report(missions, variants, seed, wall_s, jobs, dask_scheduler,
                               faults, limit)
        (out / 'summary.md').write_text(report + '\n', encoding='utf-8')
        write_plots(missions, variants, out)
    return missions


def main(argv: Sequence[str] | None = None) -> int:
    """
    Run the command line and return the exit status.

    0 after a run, 2 on invalid arguments (the message names the option).
    """
    parser = argparse.ArgumentParser(prog='python -m koopman_nav.bench.monte_carlo',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--count', type=int, required=True, help='missions (>= 1)')
    parser.add_argument('--seed', type=non_negative_seed, default=0,
                        help='generator seed (>= 0, default 0)')
    parser.add_argument('--jobs', type=int, default=1, help='local worker processes (>= 1)')
    parser.add_argument('--predictors', nargs='+', default=list(DEFAULT_PREDICTORS),
                        choices=VARIANTS, help='variants flown on every mission (default: '
                        '%(default)s; the references oracle and oracle_truth are added)')
    parser.add_argument('--no-references', action='store_true',
                        help='do not add the oracle references (no attribution)')
    parser.add_argument('--faults', default='none', help=f'fault preset: '
                        f'{", ".join(FAULT_PRESETS)} (default none)')
    parser.add_argument('--out', type=Path, default=None, help='output folder')
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS),
                        help='ROS 2 parameter file (default: %(default)s)')
    parser.add_argument('--config', default=str(DEFAULT_CONFIG),
                        help='generator and runner settings (default: %(default)s)')
    parser.add_argument('--solver-budget', action='store_true',
                        help="keep the parameter file's solver wall-clock budget (outcomes "
                        'may then depend on load)')
    parser.add_argument('--dask-scheduler', default=None, metavar='ADDRESS',
                        help='run on this Dask distributed scheduler (e.g. tcp://host:8786)')
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f'argument --count: expected at least 1, got {args.count}')
    if not 1 <= args.jobs <= MAX_LOCAL_JOBS:
        parser.error(f'argument --jobs: expected 1..{MAX_LOCAL_JOBS}, got {args.jobs}')
    if args.faults not in FAULT_PRESETS:
        parser.error(f'argument --faults: expected one of {", ".join(FAULT_PRESETS)}, got '
                     f'{args.faults!r}')
    variants = list(dict.fromkeys(args.predictors))
    if not args.no_references:
        variants += [v for v in REFERENCES if v not in variants]
    try:
        configs = read_configs(args.params)
        generator, _ = read_bench_config(args.config)
        probe = Scenario.from_dict(generate_mission(args.seed, 0, generator),
                                   lidar_defaults=configs.lidar)
        check_compatible(probe, configs)
        if args.out is not None:
            check_output_dir(args.out, '--out')
    except (OSError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return EXIT_INVALID
    try:
        missions = run_benchmark(args.count, args.seed, variants, args.jobs,
                                 FAULT_PRESETS[args.faults], args.out, args.dask_scheduler,
                                 args.params, args.solver_budget, args.config)
    except (OSError, TimeoutError) as error:
        if args.dask_scheduler is None:
            raise
        print(f'error: --dask-scheduler {args.dask_scheduler}: {error}', file=sys.stderr)
        return EXIT_INVALID
    rows = summarize(missions, variants)
    print(render_table(rows))
    ages = render_age_table(rows)
    if ages:
        print('\n' + ages)
    if args.out is not None:
        print(f'wrote {args.out}/summary.md, missions.jsonl, runs.jsonl and the plots',
              file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
