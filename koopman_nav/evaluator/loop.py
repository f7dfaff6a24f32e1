"""
The evaluator's closed loop: the whole pipeline of the paper in lockstep, without ROS.

:func:`evaluate` flies a scenario through the same cores the ROS graph runs, one control period
Ts at a time:

    for scan in world.poll_scans():            # the simulator node (lidar.rate_hz, faults)
        detections = detect(scan.points, pose)     # the perception_module node
        tracks = tracker.update(scan.stamp, detections, pose)   # the obstacle_tracker node
    state = world.odometry()                   # the odometry (latency and noise faults)
    output = control.step(t, p, v, goal, tracks)   # the koopman_mpc node (koopman_nav.pipeline)
    world.step(output.command, Ts)

until the goal is reached (within the scenario's ``goal_tolerance_m``), a collision (with an
obstacle or the ground), or the scenario's ``duration_s``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
import time
from typing import Any

from koopman_nav.evaluator.configs import check_compatible, load_configs, LoopConfigs
from koopman_nav.evaluator.metrics import run_metrics
from koopman_nav.evaluator.references import oracle_predictions, truth_detections
from koopman_nav.perception import detect, Pose
from koopman_nav.pipeline import ControlOutput, ControlStep, PREDICTORS, TrackPrediction
from koopman_nav.sim import load_scenario, Scenario, World
from koopman_nav.tracking import Track, Tracker
import numpy as np
from numpy.typing import NDArray

SHARES = ('perception_module', 'obstacle_tracker', 'koopman_mpc', 'koopman_mpc.prediction',
          'koopman_mpc.qp')  # the latency's shares, named after the graph's nodes
# Float slack [s] of the "time left" test of the loop (the times are sums of Ts).
TIME_EPS_S = 1e-9
ORACLE = 'oracle'  # the predictor that knows the true future (oracle_predictions)
EVALUATOR_PREDICTORS = (*PREDICTORS, ORACLE)
PERCEPTIONS = ('lidar', 'truth')  # the LiDAR pipeline, or detections from the ground truth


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
    predictions: per period, the predictions planned against; prediction_samples: per period,
    the history samples each of them was made from (:func:`history_samples`);
    plans_fallback: (K,) bools;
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
    prediction_samples: list[list[int | None]] = field(default_factory=list)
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


def history_samples(predictions: Sequence[TrackPrediction], tracks: Sequence[Track],
                    control: ControlStep | None) -> list[int | None]:
    """
    Return the samples of history each prediction was made from (its track's age).

    The predictor's buffer (``control``: it restarts after a gap), or without one (the
    oracle) the track's history; None for a prediction with no track (the truth oracle).
    """
    lengths = {track.track_id: len(track.times_s) for track in tracks}
    known = set(control.predictors.track_ids) if control is not None else set()
    samples: list[int | None] = []
    for prediction in predictions:
        if prediction.track_id in known:
            samples.append(control.predictors.predictor(prediction.track_id).sample_count)
        else:
            samples.append(lengths.get(prediction.track_id))
    return samples


def evaluate(scenario: Scenario | str | Path, seed: int | None = None,
             predictor: str | None = None, configs: LoopConfigs | None = None,
             stop_on_collision: bool = True, perception: str = 'lidar',
             tracker: Tracker | None = None) -> Evaluation:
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
    tracker: the tracker to run (default: a new ``Tracker(configs.tracking)``), e.g. one that
        records its updates (:mod:`koopman_nav.bench.track_identity`).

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
    tracker = tracker if tracker is not None else Tracker(configs.tracking)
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
        log.prediction_samples.append(history_samples(output.predictions, tracks,
                                                      None if oracle else control))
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
    metrics = run_metrics(log, world, time_to_goal, wall_s, horizon)
    return Evaluation(metrics, log, scenario, configs, world.seed)
