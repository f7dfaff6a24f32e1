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
from dataclasses import dataclass, replace
import math
from multiprocessing import Event, Process
import os
from pathlib import Path
import platform
import sys
import time

from koopman_nav.mpc import BACKENDS, MpcConfig, MpcPlanner, ObstaclePrediction, Plan
from matplotlib.figure import Figure
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits


@dataclass(frozen=True)
class BenchConfig:
    """
    Every constant of the benchmark protocol (see :data:`FULL` and :data:`QUICK`).

    Attributes
    ----------
    horizons: horizons H [steps] of the grid.
    obstacle_counts: obstacle counts M of the grid.
    episodes: episodes per grid cell.
    steps: planner calls per episode (Ts = 0.2 s each).
    route_m: start-goal distance [m].
    obstacle_speed_m_s: (low, high) obstacle speeds [m/s].
    max_turn_rad_s: largest turn rate of a curved obstacle path [rad/s].
    seed: seed of the episodes.
    weight_episodes: episodes of the cost-weight table.
    weight_steps: planner calls per episode of the cost-weight table (75: 15 s, time to arrive).
    target_horizon, target_obstacles: the grid cell of the targets.
    target_episodes: episodes of the target set (each ``steps`` calls).
    target_repeats: replays of the target set per backend.
    target_p50_s, target_p99_s: plan() time targets of the default backend [s].
    target_speedup: required ratio of CVXPY to the default backend's p50 plan() time.
    load_processes: busy processes of the load check (0: no check).
    backends: the backends compared, the default first.

    """

    horizons: tuple[int, ...] = (10, 15, 20, 30)
    obstacle_counts: tuple[int, ...] = (0, 1, 3, 5, 10, 20)
    episodes: int = 3
    steps: int = 50
    route_m: float = 20.0
    obstacle_speed_m_s: tuple[float, float] = (0.4, 1.5)
    max_turn_rad_s: float = 0.4
    seed: int = 20251107
    weight_episodes: int = 6
    weight_steps: int = 75
    target_horizon: int = 15
    target_obstacles: int = 5
    target_episodes: int = 4
    target_repeats: int = 3
    target_p50_s: float = 1e-3
    target_p99_s: float = 3e-3
    target_speedup: float = 20.0
    load_processes: int = 2
    backends: tuple[str, ...] = BACKENDS


FULL = BenchConfig()
QUICK = replace(FULL, episodes=1, steps=25, weight_episodes=2, target_episodes=2,
                target_repeats=1)

# Obstacles meet the route between these fractions of its length, within this lateral and
# vertical scatter [m] of it, and have radii in this range [m].
_MEET_FRACTION = (0.25, 0.85)
_LATERAL_SCATTER_M = 1.0
_VERTICAL_SCATTER_M = 0.3
_RADIUS_M = (0.2, 0.6)
# Fraction of the obstacles on straight paths; the others turn at a constant rate.
_STRAIGHT_FRACTION = 0.5
_START = np.array([0.0, 0.0, 1.5])
_GOAL_LATERAL_M = 3.0
_GOAL_VERTICAL_M = 0.5
# The episodes fly the planner's own discrete model: no command latency to compensate.
EXACT_MODEL = {'command_latency_s': 0.0}
# The UAV is "arrived" within this distance of the goal [m].
_ARRIVAL_M = 0.3


@dataclass(frozen=True)
class ObstaclePath:
    """A straight or constant-turn-rate obstacle path through ``meet`` at ``meet_time_s``."""

    meet: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    turn_rad_s: float
    meet_time_s: float
    radius_m: float

    def positions(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 3) centres [m] at ``times_s`` (N,)."""
        tau = np.asarray(times_s, dtype=np.float64) - self.meet_time_s
        if self.turn_rad_s == 0.0:
            return self.meet + np.outer(tau, self.velocity_m_s)
        speed = float(np.linalg.norm(self.velocity_m_s[:2]))
        heading = math.atan2(self.velocity_m_s[1], self.velocity_m_s[0])
        angle = heading + self.turn_rad_s * tau
        x = (np.sin(angle) - math.sin(heading)) * speed / self.turn_rad_s
        y = (math.cos(heading) - np.cos(angle)) * speed / self.turn_rad_s
        return self.meet + np.stack([x, y, np.zeros_like(x)], axis=-1)


@dataclass(frozen=True)
class Episode:
    """A closed-loop flight: the goal, the obstacle paths and the instances the planner saw."""

    goal: NDArray[np.float64]
    paths: tuple[ObstaclePath, ...]
    instances: tuple[tuple[NDArray[np.float64], list[ObstaclePrediction]], ...]
    plans: tuple[Plan, ...]


def obstacle_paths(rng: np.random.Generator, count: int, goal: NDArray[np.float64],
                   cfg: BenchConfig, cruise_m_s: float) -> tuple[ObstaclePath, ...]:
    """``count`` obstacle paths crossing the start-goal route near where the UAV will be."""
    route = goal - _START
    length = float(np.linalg.norm(route))
    direction = route / length
    side = np.array([-direction[1], direction[0], 0.0])
    paths = []
    for _ in range(count):
        along = rng.uniform(*_MEET_FRACTION) * length
        meet = (_START + direction * along + side * rng.uniform(-1.0, 1.0) * _LATERAL_SCATTER_M
                + np.array([0.0, 0.0, rng.uniform(-1.0, 1.0) * _VERTICAL_SCATTER_M]))
        angle = rng.uniform(0.0, 2.0 * math.pi)
        speed = rng.uniform(*cfg.obstacle_speed_m_s)
        turn = (0.0 if rng.random() < _STRAIGHT_FRACTION
                else rng.uniform(-1.0, 1.0) * cfg.max_turn_rad_s)
        paths.append(ObstaclePath(meet, speed * np.array([math.cos(angle), math.sin(angle), 0.0]),
                                  turn, along / cruise_m_s, rng.uniform(*_RADIUS_M)))
    return tuple(paths)


def fly(planner: MpcPlanner, goal: NDArray[np.float64], paths: Sequence[ObstaclePath],
        steps: int) -> Episode:
    """Fly ``steps`` planner calls in closed loop from rest at the start."""
    ts, horizon = planner.config.ts, planner.config.horizon_steps
    state = np.concatenate([_START, np.zeros(3)])
    instances, plans = [], []
    for step in range(steps):
        times = (step + np.arange(horizon + 1)) * ts
        predictions = [ObstaclePrediction(path.positions(times), path.radius_m) for path in paths]
        instances.append((state.copy(), predictions))
        plan = planner.plan(state, goal, predictions)
        plans.append(plan)
        state = planner.a_matrix @ state + planner.b_matrix @ plan.command
    return Episode(goal, tuple(paths), tuple(instances), tuple(plans))


def _config(horizon: int, backend: str, obstacles: int) -> MpcConfig:
    """
    Return the default planner config for a grid cell, with room for its M obstacles.

    M_max >= M, and the exact discrete model the episodes fly (no command latency).
    """
    return MpcConfig(horizon_steps=horizon, backend=backend,
                     max_obstacles=max(MpcConfig().max_obstacles, obstacles),
                     **EXACT_MODEL)


def make_episodes(cfg: BenchConfig, horizon: int, obstacles: int, count: int,
                  seed_offset: int = 0) -> list[Episode]:
    """Seeded closed-loop episodes of one grid cell, flown by a default OSQP planner."""
    rng = np.random.default_rng([cfg.seed, horizon, obstacles, seed_offset])
    episodes = []
    for _ in range(count):
        goal = _START + np.array([cfg.route_m, rng.uniform(-1.0, 1.0) * _GOAL_LATERAL_M,
                                  rng.uniform(-1.0, 1.0) * _GOAL_VERTICAL_M])
        planner = MpcPlanner(_config(horizon, 'osqp', obstacles))
        paths = obstacle_paths(rng, obstacles, goal, cfg, planner.config.max_velocity_m_s[0])
        episodes.append(fly(planner, goal, paths, cfg.steps))
    return episodes


@dataclass(frozen=True)
class Timing:
    """Per-call measurements of one backend on one grid cell."""

    plan_s: NDArray[np.float64]
    solver_s: NDArray[np.float64]
    iterations: NDArray[np.int64]
    fallbacks: int
    costs: NDArray[np.float64]
    commands: NDArray[np.float64]


def replay(backend: str, horizon: int, episodes: Sequence[Episode]) -> Timing:
    """Re-plan every episode's instances in order with a planner set up once per episode."""
    plan_s, solver_s, iterations, costs, commands, fallbacks = [], [], [], [], [], 0
    obstacles = max(len(predictions) for episode in episodes
                    for _, predictions in episode.instances)
    for episode in episodes:
        planner = MpcPlanner(_config(horizon, backend, obstacles))
        for state, predictions in episode.instances:
            start = time.perf_counter()
            plan = planner.plan(state, episode.goal, predictions)
            plan_s.append(time.perf_counter() - start)
            solver_s.append(plan.solver_time_s)
            iterations.append(plan.iterations)
            costs.append(plan.cost)
            commands.append(plan.command)
            fallbacks += plan.fallback
    return Timing(np.array(plan_s), np.array(solver_s), np.array(iterations), fallbacks,
                  np.array(costs), np.array(commands))


def _joined(timings: Sequence[Timing]) -> Timing:
    """Pool the calls of several replays, in order."""
    return Timing(*(np.concatenate([getattr(t, name) for t in timings])
                    for name in ('plan_s', 'solver_s', 'iterations')),
                  sum(t.fallbacks for t in timings),
                  *(np.concatenate([getattr(t, name) for t in timings])
                    for name in ('costs', 'commands')))


def replay_all(backends: Sequence[str], horizon: int, episodes: Sequence[Episode],
               repeats: int = 1) -> dict[str, Timing]:
    """
    Replay every backend on the same episodes, ``repeats`` times; pool each backend's calls.

    The backends take turns episode by episode, so they share the machine's load.
    """
    runs: dict[str, list[Timing]] = {backend: [] for backend in backends}
    for _ in range(repeats):
        for episode in episodes:
            for backend in backends:
                runs[backend].append(replay(backend, horizon, [episode]))
    return {backend: _joined(timings) for backend, timings in runs.items()}


def run_grid(cfg: BenchConfig) -> dict[tuple[int, int], dict[str, Timing]]:
    """Replay every backend on the same instances for every (H, M)."""
    results = {}
    for horizon in cfg.horizons:
        for obstacles in cfg.obstacle_counts:
            episodes = make_episodes(cfg, horizon, obstacles, cfg.episodes)
            results[horizon, obstacles] = replay_all(cfg.backends, horizon, episodes)
    return results


def target_episodes(cfg: BenchConfig) -> list[Episode]:
    """Return the target set: ``target_episodes`` episodes of the target cell (own seeds)."""
    return make_episodes(cfg, cfg.target_horizon, cfg.target_obstacles, cfg.target_episodes,
                         seed_offset=1)


def run_targets(cfg: BenchConfig, episodes: Sequence[Episode]) -> dict[str, Timing]:
    """Replay every backend on the target set, ``target_repeats`` times."""
    return replay_all(cfg.backends, cfg.target_horizon, episodes, cfg.target_repeats)


def _spin(stop: Event) -> None:
    """Spin until ``stop`` is set: the load of the load check."""
    while not stop.is_set():
        for _ in range(10000):
            pass


@dataclass(frozen=True)
class LoadCheck:
    """One backend's replay of the target set on a loaded machine against an idle one."""

    identical: bool
    max_command_diff_m_s: float
    loaded: Timing


def load_check(cfg: BenchConfig, episodes: Sequence[Episode],
               idle: dict[str, Timing]) -> dict[str, LoadCheck]:
    """
    Replay the target set once more per backend with ``load_processes`` busy processes.

    The commands are compared with the first idle replay's, bit for bit.
    """
    stop = Event()
    workers = [Process(target=_spin, args=(stop,), daemon=True)
               for _ in range(cfg.load_processes)]
    for worker in workers:
        worker.start()
    try:
        loaded = replay_all(cfg.backends, cfg.target_horizon, episodes)
    finally:
        stop.set()
        for worker in workers:
            worker.join()
    checks = {}
    calls = sum(len(episode.instances) for episode in episodes)
    for backend, timing in loaded.items():
        reference = idle[backend].commands[:calls]
        checks[backend] = LoadCheck(
            identical=bool(np.array_equal(reference, timing.commands)),
            max_command_diff_m_s=float(np.abs(reference - timing.commands).max()),
            loaded=timing)
    return checks


WEIGHT_VARIANTS = (
    ('paper cost (terminal 1, rate 0)', {'terminal_weight': 1.0,
                                         'input_rate_weight': (0.0,) * 3}),
    ('terminal weight only', {'input_rate_weight': (0.0,) * 3}),
    ('input-rate weight only', {'terminal_weight': 1.0}),
    ('default (both)', {}),
)


def weight_study(cfg: BenchConfig) -> list[dict[str, float | str]]:
    """Fly the same crossing episodes (H = 15, 3 obstacles) with each cost variant."""
    rng = np.random.default_rng([cfg.seed, 1])
    setups = []
    for _ in range(cfg.weight_episodes):
        goal = _START + np.array([cfg.route_m, rng.uniform(-1.0, 1.0) * _GOAL_LATERAL_M, 0.0])
        setups.append((goal, obstacle_paths(rng, 3, goal, cfg, MpcConfig().max_velocity_m_s[0])))
    steps = cfg.weight_steps
    rows = []
    for name, options in WEIGHT_VARIANTS:
        arrival, overshoot, change, clearance, iterations, fallbacks = [], [], [], [], [], 0
        for goal, paths in setups:
            planner = MpcPlanner(MpcConfig(**EXACT_MODEL, **options))
            episode = fly(planner, goal, paths, steps)
            states = np.array([state for state, _ in episode.instances])
            distance = np.linalg.norm(states[:, :3] - goal, axis=1)
            arrived = np.flatnonzero(distance < _ARRIVAL_M)
            arrival.append(arrived[0] * planner.config.ts if arrived.size else math.nan)
            direction = (goal - _START) / np.linalg.norm(goal - _START)
            overshoot.append(max(0.0, float(np.max((states[:, :3] - goal) @ direction))))
            commands = np.array([plan.command for plan in episode.plans])
            change.append(float(np.mean(np.linalg.norm(np.diff(commands, axis=0), axis=1))))
            times = np.arange(steps) * planner.config.ts
            gaps = [np.linalg.norm(states[:, :3] - path.positions(times), axis=1) - path.radius_m
                    - planner.config.uav_radius_m for path in paths]
            clearance.append(float(np.min(gaps)) if gaps else math.inf)
            iterations.extend(plan.iterations for plan in episode.plans)
            fallbacks += sum(plan.fallback for plan in episode.plans)
        arrived_times = [value for value in arrival if math.isfinite(value)]
        rows.append({'variant': name,
                     'arrival_s': float(np.mean(arrived_times)) if arrived_times else math.nan,
                     'arrived': len(arrived_times), 'episodes': len(setups),
                     'overshoot_m': float(np.mean(overshoot)),
                     'command_change_m_s': float(np.mean(change)),
                     'min_clearance_m': float(np.min(clearance)),
                     'iterations_p50': float(np.median(iterations)), 'fallbacks': fallbacks})
    return rows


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
    """p50 plan() time against M, one line per H and backend."""
    figure = Figure(figsize=(7.5, 4.5))
    axes = figure.subplots()
    for horizon in cfg.horizons:
        for backend, style in zip(cfg.backends, ('-o', '-^', '--s', ':x')):
            times = [np.median(grid[horizon, m][backend].plan_s) * 1e3
                     for m in cfg.obstacle_counts]
            axes.plot(cfg.obstacle_counts, times, style, label=f'{backend} H={horizon}')
    axes.set_yscale('log')
    axes.set_xlabel('obstacles M')
    axes.set_ylabel('plan() p50 [ms]')
    axes.set_title('MPC solve time per backend')
    axes.grid(True, which='both', alpha=0.3)
    axes.legend(fontsize=7, ncol=2)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark, print the report and write it with the plot to ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
