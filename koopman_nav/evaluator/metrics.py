"""
The metrics of an evaluator run: the JSON object it prints.

Every distance in metres, every time in seconds unless the key says ms:

- ``collisions``: control periods that ended in a collision, with an obstacle or with the
  ground (the UAV sphere below z = 0: centre lower than the UAV radius); ``ground_collisions``:
  those with the ground (a run stops at its first collision of either kind, by default);
- ``min_clearance_m``: the smallest UAV-obstacle surface distance minus the UAV radius over the
  run (the simulator's, checked at every control period); None without obstacles. The ground
  is left out (it has its own key), so that this stays the obstacle clearance the planner's
  safety margin is about;
- ``min_ground_clearance_m``: the lowest height of the UAV sphere above the ground over the
  run (the centre's z minus the UAV radius; negative is a ground collision);
- ``path_length_m``: the length of the UAV path sampled every Ts;
- ``mpc_solve_ms`` and ``cycle_ms``: p50 and p99 of the QP solve, and of one period from the
  detection through the command (the simulator's scan and step excluded);
- ``prediction_rmse_m``: every period, each predicted track is matched to the nearest true
  obstacle centre (within :data:`MATCH_GATE_M`; farther tracks are clutter and not scored), and
  its positions at t + mu Ts, mu = 1..H, are compared with that obstacle's true centre as it
  unfolds (the instants past the end of the run are not scored); the RMSE of all these
  distances, None when nothing was scored;
- ``latency_ms``: p50, p95 and max of the end-to-end latency, from a scan (as the simulator
  hands it over) to the command planned from it: the graph's figure without the messages
  between nodes; ``latency_share_ms``: the same of each node's share of it, named as the
  graph's nodes (``perception_module``: detect(); ``obstacle_tracker``: the tracker's update;
  ``koopman_mpc``: the control step, itself split into ``koopman_mpc.prediction`` and
  ``koopman_mpc.qp``);
- ``fallbacks``: MPC plans that fell back; ``steps``: control periods simulated; ``wall_s``:
  wall time of the closed loop (construction of the world, the planner and the predictors,
  and the first imports, excluded); ``real_time_factor``: simulated seconds per wall second
  of that loop (steps * Ts / wall_s).
"""

from __future__ import annotations

from collections.abc import Sequence
import math
from typing import Any, TYPE_CHECKING

from koopman_nav.sim import World
from koopman_nav.sim.world import GROUND_Z_M
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # the log's module imports this one
    from koopman_nav.evaluator.loop import RunLog

METRIC_KEYS = ('reached_goal', 'time_to_goal_s', 'collisions', 'ground_collisions',
               'min_clearance_m', 'min_ground_clearance_m', 'path_length_m', 'mpc_solve_ms',
               'cycle_ms', 'latency_ms', 'latency_share_ms', 'prediction_rmse_m', 'fallbacks',
               'steps', 'wall_s', 'real_time_factor')
LATENCY_PERCENTILES = (50.0, 95.0)  # [%] reported percentiles of the latency (and the max)
# A predicted track farther than this [m] from every true obstacle centre is clutter (a false
# detection), not scored. Why 1.5 m: docs/design/evaluator.md, "Matching predictions to truth".
MATCH_GATE_M = 1.5
PERCENTILES = (50.0, 99.0)  # [%] reported percentiles of the timings
MS_PER_S = 1e3


def _percentiles_ms(values_s: Sequence[float]) -> dict[str, float | None]:
    """Return {'p50': ..., 'p99': ...} [ms] of ``values_s`` [s] (None without values)."""
    if not values_s:
        return {f'p{p:.0f}': None for p in PERCENTILES}
    values = np.percentile(np.asarray(values_s) * MS_PER_S, PERCENTILES)
    return {f'p{p:.0f}': float(v) for p, v in zip(PERCENTILES, values)}


def _latency_ms(values_s: Sequence[float]) -> dict[str, float | None]:
    """Return {'p50', 'p95', 'max'} [ms] of ``values_s`` [s] (None without values)."""
    keys = [f'p{p:.0f}' for p in LATENCY_PERCENTILES] + ['max']
    if not values_s:
        return dict.fromkeys(keys)
    values = np.asarray(values_s) * MS_PER_S
    figures = [*np.percentile(values, LATENCY_PERCENTILES), values.max()]
    return {key: float(value) for key, value in zip(keys, figures)}


def prediction_errors(log: RunLog, horizon_steps: int) -> NDArray[np.float64]:
    """
    Distances [m] between every scored predicted position and the truth it predicts.

    Each period k, each prediction is matched to the true obstacle whose centre at k is nearest
    its positions[0] (within :data:`MATCH_GATE_M`); positions[mu], mu = 1..H, is compared with
    that obstacle's centre at period k + mu when the run got that far.
    """
    truth = np.asarray(log.truth_centres)  # (K + 1, M, 3)
    errors = []
    if truth.ndim != 3 or truth.shape[1] == 0:
        return np.zeros(0)
    last = truth.shape[0] - 1
    for k, predictions in enumerate(log.predictions):
        for prediction in predictions:
            gaps = np.linalg.norm(truth[k] - prediction.positions[0], axis=1)
            index = int(np.argmin(gaps))
            if gaps[index] > MATCH_GATE_M:
                continue
            count = min(horizon_steps, last - k)
            if count < 1:
                continue
            future = truth[k + 1:k + 1 + count, index]
            errors.append(np.linalg.norm(prediction.positions[1:1 + count] - future, axis=1))
    return np.concatenate(errors) if errors else np.zeros(0)


def run_metrics(log: RunLog, world: World, time_to_goal: float | None, wall_s: float,
                horizon_steps: int) -> dict[str, Any]:
    """Return the JSON object of the run, keys :data:`METRIC_KEYS`."""
    positions = np.asarray(log.positions)
    errors = prediction_errors(log, horizon_steps)
    clearance = world.min_obstacle_clearance_m
    if log.clearances and log.clearances[0].size:
        clearance = min(clearance, float(log.clearances[0].min()))
    ground = world.min_ground_clearance_m
    if log.positions:
        start = float(log.positions[0][2]) - GROUND_Z_M - world.scenario.uav.radius
        ground = min(ground, start)
    metrics = {
        'reached_goal': time_to_goal is not None,
        'time_to_goal_s': None if time_to_goal is None else round(float(time_to_goal), 6),
        'collisions': int(world.collision_steps),
        'ground_collisions': int(world.ground_collision_steps),
        'min_clearance_m': float(clearance) if math.isfinite(clearance) else None,
        'min_ground_clearance_m': float(ground) if math.isfinite(ground) else None,
        'path_length_m': float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum()),
        'mpc_solve_ms': _percentiles_ms(log.solve_s),
        'cycle_ms': _percentiles_ms(log.cycle_s),
        'latency_ms': _latency_ms(log.cycle_s),
        'latency_share_ms': {share: _latency_ms(values) for share, values in
                             log.shares_s.items()},
        'prediction_rmse_m': float(np.sqrt(np.mean(errors ** 2))) if errors.size else None,
        'fallbacks': int(sum(log.plans_fallback)),
        'steps': len(log.times_s),
        'wall_s': float(wall_s),
        'real_time_factor': (float(len(log.times_s) * world.scenario.ts / wall_s)
                             if wall_s > 0 else None),
    }
    assert tuple(metrics) == METRIC_KEYS
    return metrics
