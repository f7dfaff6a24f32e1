"""
The MPC benchmark's timing: every backend re-plans the same episodes, idle and under load.

Every backend, set up once per episode, re-plans the recorded instances in order, as a 5 Hz
loop does, so the warm starts work as on the vehicle; the backends take turns episode by
episode, in one process, so they share the machine's load. Timed is the wall time of
``MpcPlanner.plan`` and the solver's own solve time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing import Event, Process
import time

from koopman_nav.bench.mpc_episodes import BenchConfig, Episode, make_episodes, planner_config
from koopman_nav.mpc import MpcPlanner
import numpy as np
from numpy.typing import NDArray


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
        planner = MpcPlanner(planner_config(horizon, backend, obstacles))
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
