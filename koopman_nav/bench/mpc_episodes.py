"""
The MPC benchmark's closed-loop episodes, and the cost-weight study that flies them.

An episode puts a UAV at rest 20 m from its goal with M obstacles crossing its route on straight
or curved (constant turn rate) paths, timed to meet it; the obstacles' true future positions
are their predictions. It is flown by a default OSQP planner on the exact discrete model, which
records the instances (state, goal, predictions) that every backend then re-plans.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
import math

from koopman_nav.mpc import BACKENDS, MpcConfig, MpcPlanner, ObstaclePrediction, Plan
import numpy as np
from numpy.typing import NDArray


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


def planner_config(horizon: int, backend: str, obstacles: int) -> MpcConfig:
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
        planner = MpcPlanner(planner_config(horizon, 'osqp', obstacles))
        paths = obstacle_paths(rng, obstacles, goal, cfg, planner.config.max_velocity_m_s[0])
        episodes.append(fly(planner, goal, paths, cfg.steps))
    return episodes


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
