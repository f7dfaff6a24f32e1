"""
The headless closed loop.

koopman_nav.pipeline (the koopman_mpc node's per-period logic) and the evaluator that flies a
scenario through simulator, perception, tracker, prediction and MPC.
"""

from __future__ import annotations

from dataclasses import replace
import json
import math
from pathlib import Path
import subprocess
import sys

from koopman_nav.evaluate import evaluate, load_configs, METRIC_KEYS, prediction_errors, RunLog
from koopman_nav.mpc import MpcConfig
from koopman_nav.parameters import read_node_parameters
from koopman_nav.pipeline import ControlStep, ObstaclePredictors, PipelineConfig, TrackPrediction
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.sim import Scenario
from koopman_nav.tracking import Track, TrackStatus
import numpy as np
import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = REPO_ROOT / 'config' / 'scenarios'
PAPER_MISSION = SCENARIOS / 'paper_three_movers.yaml'
TS = 0.2
HORIZON = MpcConfig().horizon_steps
TOLERANCE = 1e-9


@pytest.fixture(scope='module')
def paper_run():
    return evaluate(PAPER_MISSION, seed=0)


def _track(track_id: int, times: np.ndarray, positions: np.ndarray,
           status: TrackStatus = TrackStatus.CONFIRMED, radius: float = 0.5) -> Track:
    return Track(track_id, status, float(times[0]), float(times[-1]), len(times), times,
                 positions, positions, positions[-1], np.zeros(3), radius)


def _line(t_end: float, velocity=(0.5, 0.0, 0.0), samples: int = 10) -> tuple:
    times = t_end - TS * np.arange(samples - 1, -1, -1)
    return times, times[:, None] * np.asarray(velocity)[None, :]


# --- the paper's mission --------------------------------------------------------------------

def test_paper_mission_reaches_the_goal_without_collision(paper_run):
    metrics = paper_run.metrics
    assert tuple(metrics) == METRIC_KEYS
    assert metrics['reached_goal'] is True, metrics
    assert metrics['collisions'] == 0, metrics
    assert metrics['min_clearance_m'] > 0.0
    assert metrics['ground_collisions'] == 0 and metrics['min_ground_clearance_m'] > 0.0
    assert metrics['time_to_goal_s'] <= paper_run.scenario.duration_s
    goal = np.asarray(paper_run.scenario.uav.goal)
    final = paper_run.log.positions[-1]
    assert np.linalg.norm(final - goal) <= paper_run.scenario.uav.goal_tolerance_m
    assert metrics['path_length_m'] >= np.linalg.norm(goal - paper_run.scenario.uav.start)
    assert metrics['steps'] == len(paper_run.log.commands)
    json.dumps(metrics)  # serializable as it is


def test_paper_mission_commands_are_finite_and_within_the_velocity_bound(paper_run):
    commands = np.asarray(paper_run.log.commands)
    v_max = np.asarray(paper_run.configs.mpc.max_velocity_m_s)
    assert commands.shape == (paper_run.metrics['steps'], 3)
    assert np.all(np.isfinite(commands))
    assert np.all(np.abs(commands) <= v_max + TOLERANCE)


def test_paper_mission_reports_its_wall_time(paper_run):
    # The speed target (10x real time) is measured by python -m koopman_nav.bench.closed_loop,
    # not asserted here: a loaded machine would fail a timed test.
    wall_s = paper_run.metrics['wall_s']
    assert math.isfinite(wall_s) and 0.0 < wall_s


def test_paper_mission_tracks_the_three_obstacles(paper_run):
    truth = np.asarray(paper_run.log.truth_centres)
    matched = set()
    for k, predictions in enumerate(paper_run.log.predictions):
        for prediction in predictions:
            assert prediction.positions.shape == (HORIZON + 1, 3)
            gaps = np.linalg.norm(truth[k] - prediction.positions[0], axis=1)
            if gaps.min() < 0.2:
                matched.add(int(np.argmin(gaps)))
    assert matched == {0, 1, 2}
    assert 0.0 < paper_run.metrics['prediction_rmse_m'] < 3.0


@pytest.mark.parametrize('predictor', ['static', 'constant_velocity'])
def test_baseline_predictors_fly_the_paper_mission(predictor):
    run = evaluate(PAPER_MISSION, seed=0, predictor=predictor)
    assert run.configs.pipeline.predictor == predictor
    assert tuple(run.metrics) == METRIC_KEYS
    assert np.all(np.isfinite(np.asarray(run.log.commands)))
    predictions = [p.positions for ps in run.log.predictions for p in ps]
    assert predictions
    for positions in predictions:
        if predictor == 'static':
            np.testing.assert_array_equal(positions, np.repeat(positions[:1], HORIZON + 1, 0))
        else:  # after the newest sample, a straight line at constant speed
            np.testing.assert_allclose(np.diff(positions[1:], 2, axis=0), 0.0, atol=1e-9)


def _underground_goal() -> Scenario:
    """
    Return a scenario without obstacles whose goal is 1 m below the ground.

    The planner is pulled into it. The loader rejects such a goal, so it is put there after
    loading, as a goal topic could.
    """
    scenario = Scenario.from_dict({
        'name': 'underground_goal', 'duration_s': 6.0, 'ts': TS,
        'uav': {'start': [0.0, 0.0, 1.5], 'goal': [6.0, 0.0, 1.0], 'radius': 0.3,
                'goal_tolerance_m': 0.3},
        'obstacles': []})
    return replace(scenario, uav=replace(scenario.uav, goal=(6.0, 0.0, -1.0)))


def test_ground_contact_is_a_collision_and_the_floor_prevents_it():
    configs = load_configs()
    unfloored = replace(configs, mpc=replace(configs.mpc, altitude_floor=False))
    crash = evaluate(_underground_goal(), seed=0, configs=unfloored).metrics
    assert crash['collisions'] == crash['ground_collisions'] == 1  # the run stops at it
    assert crash['reached_goal'] is False and crash['min_ground_clearance_m'] < 0.0
    assert crash['min_clearance_m'] is None  # no obstacle: the ground has its own key
    floored = evaluate(_underground_goal(), seed=0, configs=configs).metrics
    assert floored['collisions'] == floored['ground_collisions'] == 0
    floor_clearance = configs.mpc.min_altitude_m - 0.3
    assert floored['min_ground_clearance_m'] == pytest.approx(floor_clearance, abs=0.1)
    assert floored['steps'] == round(6.0 / TS)  # flown to the time limit, held at the floor


# --- the pipeline -------------------------------------------------------------------------

def test_one_predictor_per_track_id_and_vanished_ids_dropped():
    predictors = ObstaclePredictors(HORIZON, KoopmanConfig(ts=TS))
    t = 2.0
    one, two = _track(1, *_line(t)), _track(2, *_line(t, (0.0, 0.5, 0.0)))
    predictors.update(t, [one, two])
    assert predictors.track_ids == [1, 2]
    kept = predictors.predictor(2)
    assert kept.sample_count == 10
    t += TS
    two = _track(2, *_line(t, (0.0, 0.5, 0.0), samples=11))
    three = _track(3, *_line(t, samples=1), status=TrackStatus.TENTATIVE)
    predictors.update(t, [two, three])
    assert predictors.track_ids == [2, 3]
    assert predictors.predictor(2) is kept
    assert kept.sample_count == 11  # only the new sample was appended
    with pytest.raises(KeyError):
        predictors.predictor(1)
    predictions = predictors.predict(t, [two, three])
    assert [p.track_id for p in predictions] == [2]  # tentative tracks are not planned against
    predictors.update(t + TS, [])
    assert predictors.track_ids == []


def test_koopman_predictors_are_refitted_every_koopman_period():
    config = KoopmanConfig(ts=TS)
    predictors = ObstaclePredictors(HORIZON, config)
    periods = 11
    for k in range(periods):
        t = 2.0 + k * TS
        predictors.update(t, [_track(1, *_line(t, samples=10 + k))])
    per_refit = int(round(config.koopman_period_s / TS))
    assert predictors.refits == 1 + (periods - 1) // per_refit


@pytest.mark.parametrize('predictor', ['koopman', 'constant_velocity', 'static', 'gp'])
def test_predictions_start_now_over_the_horizon(predictor):
    predictors = ObstaclePredictors(HORIZON, KoopmanConfig(ts=TS),
                                    PipelineConfig(predictor=predictor))
    t = 2.0
    track = _track(7, *_line(t))
    predictors.update(t, [track])
    [prediction] = predictors.predict(t, [track])
    assert isinstance(prediction, TrackPrediction)
    assert prediction.positions.shape == (HORIZON + 1, 3)
    assert prediction.radius == 0.5
    np.testing.assert_allclose(prediction.positions[0], track.position, atol=1e-6)
    if predictor == 'constant_velocity':
        expected = track.position + 0.5 * TS * np.arange(HORIZON + 1)[:, None] * np.array(
            [1.0, 0.0, 0.0])
        np.testing.assert_allclose(prediction.positions, expected, atol=1e-9)


def test_a_coasting_track_is_predicted_from_now_not_from_its_last_sample():
    predictors = ObstaclePredictors(HORIZON, KoopmanConfig(ts=TS),
                                    PipelineConfig(predictor='constant_velocity'))
    last_seen, lag = 2.0, 3
    track = _track(1, *_line(last_seen), status=TrackStatus.COASTING)
    now = last_seen + lag * TS
    predictors.update(now, [track])
    [prediction] = predictors.predict(now, [track])
    speed = 0.5
    np.testing.assert_allclose(prediction.positions[0, 0], speed * now, atol=1e-9)
    np.testing.assert_allclose(prediction.positions[-1, 0], speed * (now + HORIZON * TS),
                               atol=1e-9)


def test_control_step_plans_around_the_predictions():
    control = ControlStep()
    t = 2.0
    times = t - TS * np.arange(9, -1, -1)
    track = _track(1, times, np.tile([3.0, 0.0, 2.0], (10, 1)))
    output = control.step(t, [0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [6.0, 0.0, 2.0], [track])
    assert len(output.predictions) == 1
    assert output.command.shape == (3,)
    assert np.all(np.isfinite(output.command))
    assert not output.plan.fallback
    distance = MpcConfig().uav_radius_m + 0.5 + MpcConfig().safety_margin_m
    gaps = np.linalg.norm(output.plan.states[:, :3] - [3.0, 0.0, 2.0], axis=1)
    assert gaps.min() >= distance - 0.05  # the dodecahedron face lies inside the sphere


def test_pipeline_options_are_validated():
    with pytest.raises(ValueError, match='predictor'):
        PipelineConfig(predictor='oracle')
    with pytest.raises(ValueError, match='feed'):
        PipelineConfig(feed='filtered')
    with pytest.raises(ValueError, match='unknown pipeline option'):
        PipelineConfig.from_parameters({'pipeline.horizon': 3})
    assert PipelineConfig.from_parameters({'mpc.ts': 0.2}) == PipelineConfig()
    with pytest.raises(ValueError, match='mpc.ts'):
        ControlStep(MpcConfig(ts=0.1), KoopmanConfig(ts=0.2))


def test_prediction_errors_score_each_prediction_against_the_unfolding_truth():
    steps = 4
    centres = [np.array([[0.1 * k, 0.0, 0.0], [50.0, 0.0, 0.0]]) for k in range(steps + 1)]
    exact = np.array([[0.1 * k, 0.0, 0.0] for k in range(HORIZON + 1)])
    clutter = np.tile([20.0, 0.0, 0.0], (HORIZON + 1, 1))  # beyond the gate: not scored
    log = RunLog(truth_centres=centres,
                 predictions=[[TrackPrediction(1, exact + [0.1 * k, 0.0, 0.0], 0.5),
                               TrackPrediction(2, clutter, 0.5)] for k in range(steps)])
    errors = prediction_errors(log, HORIZON)
    assert errors.size == steps + (steps - 1) + (steps - 2) + (steps - 3)
    np.testing.assert_allclose(errors, 0.0, atol=1e-12)


def test_load_configs_reads_the_nodes_parameter_file():
    configs = load_configs()
    parameters = read_node_parameters(REPO_ROOT / 'config' / 'koopman_nav.yaml', 'koopman_mpc')
    assert configs.mpc == MpcConfig.from_parameters(parameters)
    assert configs.pipeline.predictor == 'koopman'
    assert load_configs(predictor='static').pipeline.predictor == 'static'
    assert math.isclose(configs.prediction.ts, configs.mpc.ts)


# --- the command line ---------------------------------------------------------------------

def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'koopman_nav.evaluate', *args],
                          capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)


@pytest.mark.process
def test_cli_prints_one_json_object_and_writes_the_figures(tmp_path):
    scenario = yaml.safe_load(PAPER_MISSION.read_text())
    scenario['duration_s'] = 4.0
    short = tmp_path / 'short.yaml'
    short.write_text(yaml.safe_dump(scenario))
    result = _run_cli(str(short), '--seed', '1', '--predictor', 'constant_velocity',
                      '--json', str(tmp_path / 'out.json'), '--plots', str(tmp_path / 'plots'))
    assert result.returncode == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert tuple(metrics) == METRIC_KEYS
    assert metrics['steps'] == 20 and metrics['reached_goal'] is False
    assert metrics['time_to_goal_s'] is None
    assert set(metrics['mpc_solve_ms']) == set(metrics['cycle_ms']) == {'p50', 'p99'}
    assert json.loads((tmp_path / 'out.json').read_text()) == metrics
    for name in ('trajectory_3d.png', 'distance.png', 'avoidance_top.png'):
        assert (tmp_path / 'plots' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.process
def test_cli_rejects_a_malformed_scenario_with_status_2(tmp_path):
    bad = tmp_path / 'bad.yaml'
    scenario = yaml.safe_load(PAPER_MISSION.read_text())
    scenario['obstacles'][0]['radius'] = -1.0
    bad.write_text(yaml.safe_dump(scenario))
    result = _run_cli(str(bad))
    assert result.returncode == 2
    assert 'obstacles[0].radius' in result.stderr
    assert result.stdout == ''
