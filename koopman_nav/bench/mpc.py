"""MPC planner benchmark: solve time of the OSQP backend against the CVXPY backend, and targets.

Run ``python -m koopman_nav.bench.mpc [--quick] [--out DIR]``. It prints a Markdown report and
writes ``report.md`` and ``scaling.png`` to DIR (default ``results/mpc``).

Protocol: for every horizon H and obstacle count M, seeded episodes put a UAV at rest 20 m
from its goal with M obstacles crossing its route on straight or curved (constant turn rate)
paths, timed to meet it; the obstacles' true future positions are their predictions. Each
episode is flown in closed loop (the exact discrete model) by an OSQP planner, which records
the sequence of consecutive instances (state, goal, predictions). Both backends, each set up
once per episode (M_max = max(10, M)), then re-plan the same sequences in order, as a 5 Hz
loop does, so the OSQP warm start works as it would on the vehicle. Timed is the wall time of
``MpcPlanner.plan`` (validation, face selection, QP update and solve) and, for OSQP, its own
solve time. A second table flies the same crossing episodes with the paper's cost and with the
extra weights, to show what the terminal and input-rate weights do. BLAS runs single-threaded.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, replace
import math
import os
from pathlib import Path
import platform
import sys
import time

from matplotlib.figure import Figure
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from koopman_nav.mpc import MpcConfig, MpcPlanner, ObstaclePrediction, Plan


@dataclass(frozen=True)
class BenchConfig:
    """Every constant of the benchmark protocol (see :data:`FULL` and :data:`QUICK`).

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
    target_p50_s, target_p99_s: OSQP plan() time targets [s].
    target_speedup: required ratio of CVXPY to OSQP p50 plan() time.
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
    target_p50_s: float = 2e-3
    target_p99_s: float = 5e-3
    target_speedup: float = 20.0


FULL = BenchConfig()
QUICK = replace(FULL, episodes=1, steps=25, weight_episodes=2)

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
    """The default planner for a grid cell, with room for its M obstacles (M_max >= M)."""
    return MpcConfig(horizon_steps=horizon, backend=backend,
                     max_obstacles=max(MpcConfig().max_obstacles, obstacles))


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


def run_grid(cfg: BenchConfig) -> dict[tuple[int, int], dict[str, Timing]]:
    """Both backends on the same instances for every (H, M)."""
    results = {}
    for horizon in cfg.horizons:
        for obstacles in cfg.obstacle_counts:
            episodes = make_episodes(cfg, horizon, obstacles, cfg.episodes)
            results[horizon, obstacles] = {backend: replay(backend, horizon, episodes)
                                           for backend in ('osqp', 'cvxpy')}
    return results


WEIGHT_VARIANTS = (
    ('paper cost (terminal 1, rate 0)', dict(terminal_weight=1.0, input_rate_weight=(0.0,) * 3)),
    ('terminal weight only', dict(input_rate_weight=(0.0,) * 3)),
    ('input-rate weight only', dict(terminal_weight=1.0)),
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
            planner = MpcPlanner(MpcConfig(**options))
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
        rows.append(dict(variant=name,
                         arrival_s=float(np.mean(arrived_times)) if arrived_times else math.nan,
                         arrived=len(arrived_times), episodes=len(setups),
                         overshoot_m=float(np.mean(overshoot)),
                         command_change_m_s=float(np.mean(change)),
                         min_clearance_m=float(np.min(clearance)),
                         iterations_p50=float(np.median(iterations)), fallbacks=fallbacks))
    return rows


def _load_average() -> str:
    """The 1-minute load average (other processes inflate the p99 times), or 'n/a'."""
    try:
        return f'{os.getloadavg()[0]:.1f}'
    except OSError:
        return 'n/a'


def _ms(value: float) -> str:
    return f'{value * 1e3:.2f}'


def render_report(cfg: BenchConfig, grid: dict[tuple[int, int], dict[str, Timing]],
                  weights: list[dict[str, float | str]], quick: bool) -> str:
    """The Markdown report."""
    lines = ['# MPC planner benchmark', '',
             f'{"Quick" if quick else "Full"} run, {platform.processor() or platform.machine()}, '
             f'{os.cpu_count()} cores, load average {_load_average()} at the end, '
             f'Python {sys.version.split()[0]}, BLAS single-threaded. '
             f'{cfg.episodes} episode(s) x {cfg.steps} consecutive plan() calls per cell, the '
             'same instances for both backends; M_max = max(10, M). Times in ms. The first call '
             'of each episode is timed too (for CVXPY it compiles the DPP problem, which sets its '
             'p99).', '',
             '| H | M | OSQP plan p50 | OSQP plan p99 | OSQP solver p50 | OSQP iter p50 | '
             'OSQP iter p99 | OSQP fallbacks | CVXPY plan p50 | CVXPY plan p99 | CVXPY iter p50 '
             '| CVXPY fallbacks | ratio p50 | cost rel. diff p50 | command diff max [m/s] |',
             '|' + '---|' * 15]
    for (horizon, obstacles), timing in grid.items():
        ours, theirs = timing['osqp'], timing['cvxpy']
        both = np.isfinite(ours.costs) & np.isfinite(theirs.costs)
        relative = (np.abs(ours.costs[both] - theirs.costs[both])
                    / np.maximum(np.abs(theirs.costs[both]), 1e-12))
        command = np.abs(ours.commands[both] - theirs.commands[both]).max() if both.any() else 0
        ratio = np.median(theirs.plan_s) / np.median(ours.plan_s)
        lines.append(
            f'| {horizon} | {obstacles} | {_ms(np.median(ours.plan_s))} | '
            f'{_ms(np.percentile(ours.plan_s, 99))} | {_ms(np.median(ours.solver_s))} | '
            f'{np.median(ours.iterations):.0f} | {np.percentile(ours.iterations, 99):.0f} | '
            f'{ours.fallbacks} | {_ms(np.median(theirs.plan_s))} | '
            f'{_ms(np.percentile(theirs.plan_s, 99))} | {np.median(theirs.iterations):.0f} | '
            f'{theirs.fallbacks} | {ratio:.1f} | '
            f'{np.median(relative) if relative.size else 0:.1e} | {command:.3f} |')
    target = grid.get((cfg.target_horizon, cfg.target_obstacles))
    lines += ['', f'## Targets (H = {cfg.target_horizon}, M = {cfg.target_obstacles})', '',
              '| target | measured | result |', '|---|---|---|']
    if target is not None:
        ours, theirs = target['osqp'], target['cvxpy']
        p50, p99 = np.median(ours.plan_s), np.percentile(ours.plan_s, 99)
        ratio = np.median(theirs.plan_s) / p50
        for name, measured, passed in (
                (f'OSQP plan() p50 <= {_ms(cfg.target_p50_s)} ms', f'{_ms(p50)} ms',
                 p50 <= cfg.target_p50_s),
                (f'OSQP plan() p99 <= {_ms(cfg.target_p99_s)} ms', f'{_ms(p99)} ms',
                 p99 <= cfg.target_p99_s),
                (f'CVXPY / OSQP p50 >= {cfg.target_speedup:.0f}', f'{ratio:.1f}',
                 ratio >= cfg.target_speedup),
                ('CVXPY plan() p50 < 100 ms (the paper)', f'{_ms(np.median(theirs.plan_s))} ms',
                 np.median(theirs.plan_s) < 0.1)):
            lines.append(f'| {name} | {measured} | {"PASS" if passed else "MISS"} |')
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
        for backend, style in (('osqp', '-o'), ('cvxpy', '--s')):
            times = [np.median(grid[horizon, m][backend].plan_s) * 1e3
                     for m in cfg.obstacle_counts]
            axes.plot(cfg.obstacle_counts, times, style, label=f'{backend} H={horizon}')
    axes.set_yscale('log')
    axes.set_xlabel('obstacles M')
    axes.set_ylabel('plan() p50 [ms]')
    axes.set_title('MPC solve time, OSQP (solid) vs CVXPY (dashed)')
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
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    with threadpool_limits(limits=1):
        grid = run_grid(cfg)
        weights = weight_study(cfg)
    report = render_report(cfg, grid, weights, args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'report.md').write_text(report, encoding='utf-8')
    plot_scaling(cfg, grid, args.out / 'scaling.png')
    print(report)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
