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
  of that loop (steps * Ts / wall_s);
- ``prediction_by_age``: the scored predictions by the age of their track (the samples of
  history they were made from): the share from tracks younger than :data:`YOUNG_SAMPLES`
  samples, and per age bin the RMSE over the horizon and 1 s and 3 s ahead
  (:func:`prediction_by_age`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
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
               'steps', 'wall_s', 'real_time_factor', 'prediction_by_age')
LATENCY_PERCENTILES = (50.0, 95.0)  # [%] reported percentiles of the latency (and the max)
# A predicted track farther than this [m] from every true obstacle centre is clutter (a false
# detection), not scored. Why 1.5 m: docs/design/evaluator.md, "Matching predictions to truth".
MATCH_GATE_M = 1.5
PERCENTILES = (50.0, 99.0)  # [%] reported percentiles of the timings
MS_PER_S = 1e3
# The track-age figures (prediction_by_age): a history of fewer than YOUNG_SAMPLES samples is a
# young track (the 12: 2.4 s at Ts = 0.2 s); the bins [low, high) in samples; the
# horizons [s] of the centre errors reported per bin.
YOUNG_SAMPLES = 12
AGE_BINS = (('<12', 0, 12), ('12-25', 12, 25), ('25-50', 25, 50), ('>=50', 50, math.inf))
AHEAD_S = (1.0, 3.0)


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


def _scored(log: RunLog, horizon_steps: int
            ) -> Iterator[tuple[int, int, NDArray[np.float64]]]:
    """
    Yield (period k, prediction index, distances (count,) [m]) of every scored prediction.

    Each period k, each prediction is matched to the true obstacle whose centre at k is nearest
    its positions[0] (within :data:`MATCH_GATE_M`); positions[mu], mu = 1..H, is compared with
    that obstacle's centre at period k + mu when the run got that far (count of them).
    """
    truth = np.asarray(log.truth_centres)  # (K + 1, M, 3)
    if truth.ndim != 3 or truth.shape[1] == 0:
        return
    last = truth.shape[0] - 1
    for k, predictions in enumerate(log.predictions):
        for index, prediction in enumerate(predictions):
            gaps = np.linalg.norm(truth[k] - prediction.positions[0], axis=1)
            nearest = int(np.argmin(gaps))
            if gaps[nearest] > MATCH_GATE_M:
                continue
            count = min(horizon_steps, last - k)
            if count < 1:
                continue
            future = truth[k + 1:k + 1 + count, nearest]
            yield k, index, np.linalg.norm(prediction.positions[1:1 + count] - future, axis=1)


def prediction_errors(log: RunLog, horizon_steps: int) -> NDArray[np.float64]:
    """
    Distances [m] between every scored predicted position and the truth it predicts.

    Each period k, each prediction is matched to the true obstacle whose centre at k is nearest
    its positions[0] (within :data:`MATCH_GATE_M`); positions[mu], mu = 1..H, is compared with
    that obstacle's centre at period k + mu when the run got that far.
    """
    errors = [distances for _, _, distances in _scored(log, horizon_steps)]
    return np.concatenate(errors) if errors else np.zeros(0)


def age_bin(samples: int | None) -> str | None:
    """Return the label of the :data:`AGE_BINS` bin of a history of ``samples`` samples."""
    if samples is None:
        return None
    for label, low, high in AGE_BINS:
        if low <= samples < high:
            return label
    return None


def _rmse(sum_squares: float, count: int) -> float | None:
    return math.sqrt(sum_squares / count) if count else None


def prediction_by_age(log: RunLog, horizon_steps: int, ts: float) -> dict[str, Any]:
    """
    Return the closed-loop prediction error by the age of the track predicted.

    The age is the history the prediction was made from (``log.prediction_samples``, in
    samples). Only the predictions scored by :func:`prediction_errors` count (matched to a true
    obstacle). ``young_share``: the share of them made from fewer than
    :data:`YOUNG_SAMPLES` samples; per bin of :data:`AGE_BINS`: ``predictions``, ``rmse_m``
    (every step of the horizon, ``distances`` of them), and the centre errors
    ``ahead_s`` = 1 and 3 s ahead (RMSE over the ``scored_*`` predictions that reach that far).
    """
    steps = {f'{ahead:g}s': int(round(ahead / ts)) for ahead in AHEAD_S}
    sums = {label: {'predictions': 0, 'distances': 0, 'sum_squares': 0.0,
                    **{f'scored_{key}': 0 for key in steps},
                    **{f'squares_{key}': 0.0 for key in steps}} for label, _, _ in AGE_BINS}
    young = total = 0
    samples = log.prediction_samples
    for k, index, distances in _scored(log, horizon_steps):
        count = samples[k][index] if k < len(samples) and index < len(samples[k]) else None
        label = age_bin(count)
        if label is None:
            continue
        total += 1
        young += count < YOUNG_SAMPLES
        entry = sums[label]
        entry['predictions'] += 1
        entry['distances'] += distances.size
        entry['sum_squares'] += float(np.dot(distances, distances))
        for key, step in steps.items():
            if 1 <= step <= distances.size:
                entry[f'scored_{key}'] += 1
                entry[f'squares_{key}'] += float(distances[step - 1] ** 2)
    bins = {}
    for label, entry in sums.items():
        bins[label] = {'predictions': entry['predictions'], 'distances': entry['distances'],
                       'rmse_m': _rmse(entry['sum_squares'], entry['distances'])}
        for key in steps:
            bins[label][f'rmse_{key}_m'] = _rmse(entry[f'squares_{key}'],
                                                 entry[f'scored_{key}'])
            bins[label][f'scored_{key}'] = entry[f'scored_{key}']
    return {'young_samples': YOUNG_SAMPLES, 'predictions': total,
            'young_share': young / total if total else None, 'bins': bins}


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
        'prediction_by_age': prediction_by_age(log, horizon_steps, world.scenario.ts),
    }
    assert tuple(metrics) == METRIC_KEYS
    return metrics
