"""
Headless evaluator: the whole pipeline of the paper in lockstep, without ROS.

``python -m koopman_nav.evaluate SCENARIO.yaml [--seed N] [--predictor koopman|gp|
constant_velocity|static|oracle] [--perception lidar|truth] [--params FILE] [--json FILE]
[--plots DIR]`` flies a scenario through the same cores the ROS graph runs, one control period
Ts at a time:

    for scan in world.poll_scans():            # the simulator node (lidar.rate_hz, faults)
        detections = detect(scan.points, pose)     # the perception_module node
        tracks = tracker.update(scan.stamp, detections, pose)   # the obstacle_tracker node
    state = world.odometry()                   # the odometry (latency and noise faults)
    output = control.step(t, p, v, goal, tracks)   # the koopman_mpc node (koopman_nav.pipeline)
    world.step(output.command, Ts)

References that attribute failures (docs/monte_carlo.md): ``--predictor oracle`` plans against
the obstacles' true future centres and radii (:func:`oracle_predictions`); ``--perception
truth`` feeds the tracker detections made from the ground truth, with no LiDAR (with the oracle,
every obstacle within the LiDAR's range is planned against, no tracker at all).

until the goal is reached (within the scenario's ``goal_tolerance_m``), a collision (with an
obstacle or the ground), or the scenario's ``duration_s``. It prints one JSON object
(:data:`METRIC_KEYS`) and exits 0 whatever the outcome; a scenario or parameter file that does not
validate, a scenario ``ts`` that is not the parameters', a negative ``--seed`` or an output
path that cannot be written (checked before the mission) exits 2 with a message naming the
key or option on stderr. The parameters are those of the nodes, read from the
same ROS 2 parameter file (``config/koopman_nav.yaml`` by default), so the graph and the evaluator
fly the same loop.

``--plots DIR`` writes the paper's mission figures (Figs. 6-8) as PNGs: ``trajectory_3d.png``,
``distance.png`` and ``avoidance_top.png``.

Metrics (every distance in metres, every time in seconds unless the key says ms):

- ``collisions``: control periods that ended in a collision, with an obstacle or with the
  ground (the UAV sphere below z = 0: centre lower than the UAV radius); ``ground_collisions``:
  those with the ground (a run stops at its first collision of either kind, by default);
- ``min_clearance_m``: the smallest UAV-obstacle surface distance minus the UAV radius over the
  run (the simulator's, checked at every control period); None without obstacles. The ground
  is left out (it has its own key below), so that this stays the obstacle clearance the
  planner's safety margin is about;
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

import argparse
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
import json
import math
import os
from pathlib import Path
import sys
import time
from typing import Any

from koopman_nav.mpc import MpcConfig
from koopman_nav.parameters import read_node_parameters
from koopman_nav.perception import detect, PerceptionConfig, Pose
from koopman_nav.pipeline import (ControlOutput, ControlStep, PipelineConfig, PREDICTORS,
                                  TrackPrediction)
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.sim import LidarSpec, load_scenario, Scenario, UavSimConfig, World
from koopman_nav.sim.world import GROUND_Z_M
from koopman_nav.tracking import Track, Tracker, TrackerConfig
import numpy as np
from numpy.typing import NDArray
import yaml

DEFAULT_PARAMETERS = Path(__file__).resolve().parents[1] / 'config' / 'koopman_nav.yaml'
METRIC_KEYS = ('reached_goal', 'time_to_goal_s', 'collisions', 'ground_collisions',
               'min_clearance_m', 'min_ground_clearance_m', 'path_length_m', 'mpc_solve_ms',
               'cycle_ms', 'latency_ms', 'latency_share_ms', 'prediction_rmse_m', 'fallbacks',
               'steps', 'wall_s', 'real_time_factor')
LATENCY_PERCENTILES = (50.0, 95.0)  # [%] reported percentiles of the latency (and the max)
SHARES = ('perception_module', 'obstacle_tracker', 'koopman_mpc', 'koopman_mpc.prediction',
          'koopman_mpc.qp')  # the latency's shares, named after the graph's nodes
# A predicted track farther than this [m] from every true obstacle centre is clutter (a false
# detection), not scored. Why 1.5 m: docs/design/evaluator.md, "Matching predictions to truth".
MATCH_GATE_M = 1.5
PERCENTILES = (50.0, 99.0)  # [%] reported percentiles of the timings
MS_PER_S = 1e3
# Instants of the top-view avoidance figure (Fig. 8): this many predictions, this far apart [s],
# ending at the closest approach.
AVOIDANCE_INSTANTS = 4
AVOIDANCE_SPACING_S = 1.0
FIGURE_DPI = 120
EXIT_INVALID = 2  # exit status of a scenario or parameter file that does not validate
# Float slack [s] of the "time left" test of the loop (the times are sums of Ts).
TIME_EPS_S = 1e-9
TS_REL_TOL = 1e-9  # [-] relative tolerance of the scenario's ts against the parameters'
ORACLE = 'oracle'  # the predictor that knows the true future (oracle_predictions)
EVALUATOR_PREDICTORS = (*PREDICTORS, ORACLE)
PERCEPTIONS = ('lidar', 'truth')  # the LiDAR pipeline, or detections from the ground truth


@dataclass(frozen=True)
class LoopConfigs:
    """
    The parameters of every core in the loop, as the nodes read them.

    Attributes
    ----------
    perception, tracking, prediction, mpc, pipeline: the cores' configs.
    uav: the simulated UAV; lidar: the LiDAR defaults a scenario's ``lidar:`` overrides.

    """

    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    tracking: TrackerConfig = field(default_factory=TrackerConfig)
    prediction: KoopmanConfig = field(default_factory=KoopmanConfig)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    uav: UavSimConfig = field(default_factory=UavSimConfig)
    lidar: LidarSpec = field(default_factory=LidarSpec)


def load_configs(path: str | Path = DEFAULT_PARAMETERS, predictor: str | None = None
                 ) -> LoopConfigs:
    """
    Read every core's parameters from a ROS 2 parameter file (the nodes' own sections).

    Args
    ----
    path: the parameter file (``config/koopman_nav.yaml`` layout).
    predictor: overrides ``pipeline.predictor`` of the koopman_mpc section when given.

    Raises
    ------
    ValueError: a missing section or an invalid parameter.

    """
    mpc_node = read_node_parameters(path, 'koopman_mpc')
    simulator = read_node_parameters(path, 'simulator')
    pipeline = PipelineConfig.from_parameters(mpc_node)
    if predictor is not None:
        pipeline = replace(pipeline, predictor=predictor)
    return LoopConfigs(
        perception=PerceptionConfig.from_parameters(
            read_node_parameters(path, 'perception_module')),
        tracking=TrackerConfig.from_parameters(read_node_parameters(path, 'obstacle_tracker')),
        prediction=KoopmanConfig.from_parameters(mpc_node, 'prediction'),
        mpc=MpcConfig.from_parameters(mpc_node, 'mpc'),
        pipeline=pipeline,
        uav=UavSimConfig(**_group(simulator, 'uav', UavSimConfig)),
        lidar=LidarSpec(**_group(simulator, 'lidar', LidarSpec)))


def _group(parameters: Mapping[str, Any], prefix: str, cls: type) -> dict[str, Any]:
    """Return the ``prefix.`` parameters as keyword arguments of the dataclass ``cls``."""
    head = f'{prefix}.'
    known = {f.name for f in fields(cls)}
    options = {name[len(head):]: value for name, value in parameters.items()
               if name.startswith(head)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f'unknown {prefix} option(s) {unknown}; expected some of '
                         f'{sorted(known)}')
    return {key: tuple(value) if isinstance(value, list) else value
            for key, value in options.items()}


@dataclass
class RunLog:
    """
    Everything recorded per control period k = 0..steps-1 (the state before the step).

    Attributes
    ----------
    times_s: (K,) [s]; positions: (K + 1, 3) UAV positions [m], the last after the last step;
    velocities: (K, 3) [m/s]; commands: (K, 3) velocity references [m/s];
    truth_centres: (K + 1, M, 3) true obstacle centres [m]; truth_radii: (M,) [m];
    clearances: (K + 1, M) clearances [m] (surface distance minus the UAV radius);
    predictions: per period, the predictions planned against; plans_fallback: (K,) bools;
    solve_s, cycle_s: (K,) [s]; statuses: the plans' statuses; shares_s: {share: (K,) [s]},
    the parts of cycle_s (:data:`SHARES`).

    """

    times_s: list[float] = field(default_factory=list)
    positions: list[NDArray[np.float64]] = field(default_factory=list)
    velocities: list[NDArray[np.float64]] = field(default_factory=list)
    commands: list[NDArray[np.float64]] = field(default_factory=list)
    truth_centres: list[NDArray[np.float64]] = field(default_factory=list)
    truth_radii: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    clearances: list[NDArray[np.float64]] = field(default_factory=list)
    predictions: list[list[TrackPrediction]] = field(default_factory=list)
    plans_fallback: list[bool] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)
    cycle_s: list[float] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)
    shares_s: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SHARES})


@dataclass
class Evaluation:
    """
    The outcome of :func:`evaluate`.

    ``metrics``: the JSON object (keys :data:`METRIC_KEYS`); ``log``: the run's log;
    ``scenario``, ``configs`` and ``seed``: what was flown.
    """

    metrics: dict[str, Any]
    log: RunLog
    scenario: Scenario
    configs: LoopConfigs
    seed: int


def check_compatible(scenario: Scenario, configs: LoopConfigs) -> None:
    """
    Check that the scenario can be flown with these parameters.

    Raises ValueError naming the key for a scenario ``ts`` that is not the planner's
    (``mpc.ts``) or the tracker's (``tracking.ts``).
    """
    for name, value in (('mpc.ts', configs.mpc.ts), ('tracking.ts', configs.tracking.ts)):
        if not math.isclose(scenario.ts, value, rel_tol=TS_REL_TOL):
            raise ValueError(f"ts: the scenario's control period {scenario.ts:g} s is not the "
                             f'{name} of the parameters ({value:g} s)')


@dataclass(frozen=True)
class TruthDetections:
    """
    Detections made from the ground truth (``--perception truth``).

    ``centres`` (M, 3) [m, map] and ``radii`` (M,) [m], what
    :meth:`koopman_nav.tracking.Tracker.update` reads.
    """

    centres: NDArray[np.float64]
    radii: NDArray[np.float64]


def truth_detections(world: World, range_m: float) -> TruthDetections:
    """
    Detect every obstacle whose surface lies within ``range_m`` of the UAV centre.

    At its true centre and enclosing radius: perfect perception (no field of view, no
    occlusion).
    """
    truth = world.obstacles_truth()
    radii = world.enclosing_radii()
    near = (np.linalg.norm(truth.centers - world.uav.position, axis=1) - radii) <= range_m
    return TruthDetections(truth.centers[near], radii[near])


def oracle_predictions(world: World, t: float, ts: float, horizon_steps: int,
                       tracks: Sequence[Track] | None, range_m: float
                       ) -> list[TrackPrediction]:
    """
    Predict as the oracle: true future centres at t + mu Ts, mu = 0..H, and true radii.

    ``tracks`` None: every obstacle within ``range_m`` of the UAV (the oracle of perception,
    tracking and prediction; ids -1, -2, ... by scenario index). Otherwise one prediction per
    confirmed track: the true future of the obstacle nearest its position (within
    :data:`MATCH_GATE_M`), or the track held still when none is (clutter): the oracle of
    prediction only, on the tracks perception gives.
    """
    future = world.obstacles_future(t + ts * np.arange(horizon_steps + 1))  # (M, H + 1, 3)
    radii = world.enclosing_radii()
    if tracks is None:
        near = (np.linalg.norm(future[:, 0] - world.uav.position, axis=1) - radii) <= range_m
        return [TrackPrediction(-(index + 1), future[index], float(radii[index]))
                for index in np.flatnonzero(near)]
    predictions = []
    for track in tracks:
        if not track.confirmed:
            continue
        gaps = np.linalg.norm(future[:, 0] - track.position, axis=1) if len(radii) else (
            np.zeros(0))
        if gaps.size and gaps.min() <= MATCH_GATE_M:
            index = int(np.argmin(gaps))
            predictions.append(TrackPrediction(track.track_id, future[index],
                                               float(radii[index])))
        else:
            held = np.repeat(np.asarray(track.position)[None, :], horizon_steps + 1, axis=0)
            predictions.append(TrackPrediction(track.track_id, held, float(track.radius)))
    return predictions


def evaluate(scenario: Scenario | str | Path, seed: int | None = None,
             predictor: str | None = None, configs: LoopConfigs | None = None,
             stop_on_collision: bool = True, perception: str = 'lidar') -> Evaluation:
    """
    Fly ``scenario`` through simulator, perception, tracker, prediction and MPC in lockstep.

    Args
    ----
    scenario: a scenario, or the path of its YAML file (validated; ValueError if invalid).
    seed: the seed of the world's random streams; None uses the scenario's (as the
        simulator node's seed -1 does).
    predictor: overrides ``configs.pipeline.predictor`` ('koopman', 'gp', 'constant_velocity'
        or 'static'), or 'oracle' (:func:`oracle_predictions`: the true future and radii).
    configs: the cores' parameters (default: read from ``config/koopman_nav.yaml``).
    stop_on_collision: end the run at the first control period with a collision.
    perception: 'lidar' (the simulated LiDAR, perception and the tracker) or 'truth' (the
        tracker fed :func:`truth_detections` every period; with the oracle, no tracker at all).

    Returns
    -------
    The metrics and the log; see :class:`Evaluation`.

    Raises
    ------
    ValueError: an invalid scenario, predictor or perception, or a scenario whose ``ts`` is not
        the parameters' (:func:`check_compatible`).

    """
    configs = configs or load_configs()
    if predictor is not None and predictor not in EVALUATOR_PREDICTORS:
        raise ValueError(f'predictor: expected one of {EVALUATOR_PREDICTORS}, got {predictor!r}')
    if perception not in PERCEPTIONS:
        raise ValueError(f'perception: expected one of {PERCEPTIONS}, got {perception!r}')
    oracle = predictor == ORACLE
    if predictor is not None and not oracle:
        configs = LoopConfigs(**{**{f.name: getattr(configs, f.name) for f in fields(configs)},
                                 'pipeline': replace(configs.pipeline, predictor=predictor)})
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, lidar_defaults=configs.lidar)
    check_compatible(scenario, configs)
    world = World(scenario, seed=seed, uav_config=configs.uav)
    tracker = Tracker(configs.tracking)
    control = ControlStep(configs.mpc, configs.prediction, configs.pipeline)
    horizon = control.config.horizon_steps
    goal = np.asarray(scenario.uav.goal, dtype=np.float64)
    ts = scenario.ts
    range_m = scenario.lidar.range_m
    log = RunLog(truth_radii=world.obstacles_truth().radii)
    log.positions.append(world.uav_state().position)
    log.truth_centres.append(world.obstacles_truth().centers)
    log.clearances.append(world.clearance())
    time_to_goal = 0.0 if world.goal_reached() else None
    tracks: list[Track] = []
    wall_start = time.perf_counter()
    while (time_to_goal is None and world.time_s < scenario.duration_s - TIME_EPS_S
           and not (stop_on_collision and world.collision_steps)):
        t = world.time_s
        scans = world.poll_scans() if perception == 'lidar' else []
        state = world.odometry()
        cycle_start = time.perf_counter()
        perceive_s = track_s = 0.0
        if perception == 'truth':
            if not oracle:
                truth_pose = world.uav_state()
                start = time.perf_counter()
                tracks = tracker.update(t, truth_detections(world, range_m),
                                        truth_pose.position, truth_pose.orientation)
                track_s = time.perf_counter() - start
        else:
            for scan in scans:
                start = time.perf_counter()
                detections = detect(scan.points, Pose(scan.position, scan.orientation),
                                    configs.perception)
                detected = time.perf_counter()
                tracks = tracker.update(scan.stamp_s, detections, scan.position,
                                        scan.orientation)
                perceive_s += detected - start
                track_s += time.perf_counter() - detected
        planning = time.perf_counter()
        if oracle:
            predictions = oracle_predictions(world, t, ts, horizon,
                                             None if perception == 'truth' else tracks,
                                             range_m)
            plan = control.planner.plan(np.concatenate([state.position, state.velocity]),
                                        goal, [p.obstacle() for p in predictions])
            output = ControlOutput(plan, predictions)
        else:
            output = control.step(t, state.position, state.velocity, goal, tracks)
        end = time.perf_counter()
        cycle = end - cycle_start
        stages = output.stage_times_s
        for share, seconds in (('perception_module', perceive_s),
                               ('obstacle_tracker', track_s),
                               ('koopman_mpc', end - planning),
                               ('koopman_mpc.prediction', stages.get('prediction', 0.0)),
                               ('koopman_mpc.qp', stages.get('qp', end - planning))):
            log.shares_s[share].append(seconds)
        world.step(output.command, ts)
        log.times_s.append(t)
        log.velocities.append(state.velocity)
        log.commands.append(np.array(output.command))
        log.predictions.append(output.predictions)
        log.plans_fallback.append(bool(output.plan.fallback))
        log.solve_s.append(output.plan.solve_time_s)
        log.cycle_s.append(cycle)
        log.statuses.append(output.plan.status)
        log.positions.append(world.uav_state().position)
        log.truth_centres.append(world.obstacles_truth().centers)
        log.clearances.append(world.clearance())
        if world.goal_reached():
            time_to_goal = world.time_s
    wall_s = time.perf_counter() - wall_start
    metrics = _metrics(log, world, time_to_goal, wall_s, horizon)
    return Evaluation(metrics, log, scenario, configs, world.seed)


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


def _metrics(log: RunLog, world: World, time_to_goal: float | None, wall_s: float,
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


# --- figures (the paper's Figs. 6-8) ----------------------------------------------------------

def write_plots(evaluation: Evaluation, directory: str | Path) -> list[Path]:
    """
    Write the mission figures as PNGs into ``directory`` (created if needed).

    Returns
    -------
    The paths written: ``trajectory_3d.png`` (Fig. 6: the UAV from start to goal with the
    obstacles' paths), ``distance.png`` (Fig. 7: centre distance from the UAV to the nearest
    obstacle with the minimum distance d = R + R_i + delta the MPC imposes, and the contact
    distance R + R_i), ``avoidance_top.png`` (Fig. 8: top view of the closest avoidance with the
    obstacle's predicted paths at a few instants before it).

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    log, scenario, mpc = evaluation.log, evaluation.scenario, evaluation.configs.mpc
    positions = np.asarray(log.positions)
    truth = np.asarray(log.truth_centres)
    times = np.arange(positions.shape[0]) * scenario.ts
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    written = []

    figure = plt.figure(figsize=(8, 6))
    axes = figure.add_subplot(projection='3d')
    axes.plot(*positions.T, color='k', linewidth=2, label='UAV')
    axes.scatter(*scenario.uav.start, color='g', marker='o', label='start')
    axes.scatter(*scenario.uav.goal, color='r', marker='*', s=80, label='goal')
    for index in range(truth.shape[1]):
        axes.plot(*truth[:, index].T, color=colours[index % len(colours)], linestyle='--',
                  label=f'obstacle {index + 1}')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_zlabel('z [m]')
    axes.set_title(f'{scenario.name}: trajectory (seed {evaluation.seed})')
    axes.legend(loc='upper left', fontsize='small')
    written.append(_save(figure, directory / 'trajectory_3d.png'))

    figure, axes = plt.subplots(figsize=(8, 4))
    if truth.shape[1]:
        distances = np.linalg.norm(truth - positions[:, None, :], axis=2)  # (K + 1, M)
        clearance = np.asarray(log.clearances)
        nearest = np.argmin(clearance, axis=1)
        rows = np.arange(nearest.size)
        radii = log.truth_radii[nearest]
        axes.plot(times, distances[rows, nearest], color='k', label='distance to nearest')
        axes.plot(times, mpc.uav_radius_m + radii + mpc.safety_margin_m, color='r',
                  linestyle='--', label='d = R + R_i + delta (MPC)')
        axes.plot(times, scenario.uav.radius + radii, color='r', linestyle=':',
                  label='contact R + R_i')
    axes.set_xlabel('t [s]')
    axes.set_ylabel('centre distance [m]')
    axes.set_title('Distance from the UAV to the nearest obstacle')
    axes.legend(fontsize='small')
    axes.grid(True, alpha=0.3)
    written.append(_save(figure, directory / 'distance.png'))

    figure, axes = plt.subplots(figsize=(8, 6))
    axes.plot(positions[:, 0], positions[:, 1], color='k', linewidth=2, label='UAV')
    if truth.shape[1] and log.predictions:
        clearance = np.asarray(log.clearances)[:len(log.predictions)]
        closest_k, obstacle = np.unravel_index(int(np.argmin(clearance)), clearance.shape)
        axes.plot(truth[:, obstacle, 0], truth[:, obstacle, 1], color='b', linestyle='--',
                  label=f'obstacle {obstacle + 1} (truth)')
        spacing = max(1, int(round(AVOIDANCE_SPACING_S / scenario.ts)))
        instants = list(range(closest_k, -1, -spacing))[:AVOIDANCE_INSTANTS][::-1]
        for number, k in enumerate(instants):
            colour = colours[(number + 1) % len(colours)]
            for prediction in log.predictions[k]:
                gap = np.linalg.norm(truth[k, obstacle] - prediction.positions[0])
                if gap <= MATCH_GATE_M:
                    axes.plot(prediction.positions[:, 0], prediction.positions[:, 1],
                              color=colour, marker='.', label=f'predicted at t = '
                              f'{log.times_s[k]:.1f} s')
            axes.plot(positions[k, 0], positions[k, 1], 'o', color=colour)
            axes.add_patch(plt.Circle(tuple(truth[k, obstacle, :2]),
                                      float(log.truth_radii[obstacle]), color=colour,
                                      fill=False))
        window = positions[instants[0]:closest_k + 1 + spacing * AVOIDANCE_INSTANTS]
        centre = truth[closest_k, obstacle, :2]
        span = max(4.0, float(np.abs(window[:, :2] - centre).max()) + 1.0)
        axes.set_xlim(centre[0] - span, centre[0] + span)
        axes.set_ylim(centre[1] - span, centre[1] + span)
    axes.set_aspect('equal')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_title('Top view of the closest avoidance, with predicted paths')
    axes.legend(fontsize='small')
    axes.grid(True, alpha=0.3)
    written.append(_save(figure, directory / 'avoidance_top.png'))
    return written


def _save(figure: Any, path: Path) -> Path:
    """Save and close ``figure``."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=FIGURE_DPI)
    plt.close(figure)
    return path


# --- command line -----------------------------------------------------------------------------

def non_negative_seed(text: str) -> int:
    """Parse ``--seed`` (an argparse type): an integer >= 0 (numpy seeds cannot be negative)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a non-negative integer, got {text!r}')
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected a non-negative integer, got {value}')
    return value


def check_output_file(path: str | Path, option: str) -> None:
    """
    Raise ValueError naming ``option`` unless the file ``path`` can be written.

    Its folder exists and is writable, and the file, if it exists, is a writable file; checked
    before a run, so that a typo does not cost the run.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path('.')
    if path.is_dir():
        raise ValueError(f'{option} {path}: is a directory')
    if not parent.is_dir():
        raise ValueError(f'{option} {path}: the folder {parent} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists()
                                                    and not os.access(path, os.W_OK)):
        raise ValueError(f'{option} {path}: not writable')


def check_output_dir(path: str | Path, option: str) -> None:
    """
    Raise ValueError naming ``option`` unless the folder ``path`` can be written.

    It exists and is writable, or can be created (the nearest existing ancestor is a writable
    folder); creates nothing.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f'{option} {path}: exists and is not a directory')
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f'{option} {path}: {existing} is not a writable directory')


def main(argv: list[str] | None = None) -> int:
    """
    Run the command line and return the exit status.

    0 ran; 2 invalid arguments, scenario or parameters, with a message naming the key or
    option on stderr.
    """
    parser = argparse.ArgumentParser(prog='python -m koopman_nav.evaluate',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('scenario', help='scenario YAML file (config/scenarios/*.yaml)')
    parser.add_argument('--seed', type=non_negative_seed, default=None,
                        help="seed of the world's random streams, >= 0 (default: the "
                        "scenario's)")
    parser.add_argument('--predictor', choices=EVALUATOR_PREDICTORS, default=None,
                        help='obstacle predictor (default: the parameter file, koopman); '
                        "'oracle': the true future of the obstacles")
    parser.add_argument('--perception', choices=PERCEPTIONS, default='lidar',
                        help="'lidar' (default) or 'truth': tracks from the ground truth")
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS),
                        help='ROS 2 parameter file of the nodes (default: %(default)s)')
    parser.add_argument('--json', metavar='FILE', help='also write the JSON object to FILE')
    parser.add_argument('--plots', metavar='DIR', help="write the paper's Figs. 6-8 as PNGs")
    args = parser.parse_args(argv)
    try:
        configs = read_configs(args.params, None if args.predictor == ORACLE
                               else args.predictor)
        scenario = load_scenario(args.scenario, lidar_defaults=configs.lidar)
        check_compatible(scenario, configs)
        if args.json:
            check_output_file(args.json, '--json')
        if args.plots:
            check_output_dir(args.plots, '--plots')
    except (OSError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return EXIT_INVALID
    evaluation = evaluate(scenario, seed=args.seed, predictor=args.predictor, configs=configs,
                          perception=args.perception)
    text = json.dumps(evaluation.metrics)
    print(text)
    if args.json:
        Path(args.json).write_text(text + '\n', encoding='utf-8')
    if args.plots:
        for path in write_plots(evaluation, args.plots):
            print(f'wrote {path}', file=sys.stderr)
    return 0


def read_configs(path: str | Path, predictor: str | None = None) -> LoopConfigs:
    """
    Read the parameters as :func:`load_configs` does, with every error named.

    Every way a parameter file can be bad (unreadable, not YAML, a wrong value) raises
    ValueError or OSError naming the file and the key.
    """
    try:
        return load_configs(path, predictor)
    except yaml.YAMLError as error:
        raise ValueError(f'--params {path}: not valid YAML ({error})') from None
    except TypeError as error:
        raise ValueError(f'--params {path}: {error}') from None


if __name__ == '__main__':
    sys.exit(main())
