"""
Sensor faults, the LiDAR rate, the oracle references and refused inputs.

The faults and the LiDAR rate in the World and the evaluator, the oracle references, and the
scenarios and arguments the loader and the evaluator refuse (exit 2 naming the key).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
import re

from koopman_nav.evaluate import evaluate, load_configs, main, oracle_predictions, truth_detections
from koopman_nav.sim import Scenario, World
from koopman_nav.sim.faults import FAULT_PRESETS, FaultSpec
import numpy as np
import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
HEAD_ON = REPO_ROOT / 'config' / 'scenarios' / 'head_on.yaml'
TS = 0.2


def _document(**overrides):
    document = {'name': 'probe', 'duration_s': 8.0, 'ts': TS,
                'uav': {'start': [0.0, 0.0, 2.0], 'goal': [8.0, 0.0, 2.0], 'radius': 0.3,
                        'goal_tolerance_m': 0.3},
                'obstacles': [{'shape': 'sphere', 'radius': 0.5,
                               'motion': {'type': 'linear', 'start': [4.0, 3.0, 2.0],
                                          'velocity': [0.0, -0.5, 0.0]}}]}
    document.update(overrides)
    return document


def _scans(world, steps):
    delivered = []
    for _ in range(steps):
        delivered += [(world.time_s, scan.stamp_s) for scan in world.poll_scans()]
        world.step(np.zeros(3), TS)
    return delivered


def test_the_lidar_rate_sets_the_scans_delivered():
    fast = World(Scenario.from_dict(_document()), seed=0)
    slow = World(Scenario.from_dict(_document(lidar={'rate_hz': 1.0})), seed=0)
    assert len(_scans(fast, 25)) == 25  # 5 Hz = one per Ts
    assert [stamp for _, stamp in _scans(slow, 25)] == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0])


def test_frame_drops_latency_and_point_dropout():
    faults = {'lidar_drop_probability': 0.3, 'scan_latency_s': 0.2,
              'point_dropout_fraction': 0.5}
    world = World(Scenario.from_dict(_document(faults=faults)), seed=1)
    clean = World(Scenario.from_dict(_document()), seed=1)
    delivered = _scans(world, 200)
    assert world.scans_captured == 200
    assert 0.2 < world.scans_dropped / world.scans_captured < 0.4
    assert len(delivered) == world.scans_captured - world.scans_dropped - 1  # last in flight
    for arrival, stamp in delivered:
        assert arrival - stamp == pytest.approx(0.2)  # delivered later, stamped at capture
    points = World(Scenario.from_dict(_document(faults={'point_dropout_fraction': 0.5})),
                   seed=1).poll_scans()[0].points.shape[0]
    full = clean.poll_scans()[0].points.shape[0]
    assert 0.4 * full < points < 0.6 * full
    again = World(Scenario.from_dict(_document(faults=faults)), seed=1)
    assert _scans(again, 200) == delivered  # seeded


def test_odometry_latency_and_noise():
    latency = World(Scenario.from_dict(_document(faults={'odometry_latency_s': 0.4})), seed=0)
    truth = []
    for _ in range(10):
        truth.append(latency.uav_state().position)
        latency.step(np.array([1.0, 0.0, 0.0]), TS)
    reported = latency.odometry()
    assert reported.stamp_s == pytest.approx(latency.time_s - 0.4)
    assert np.allclose(reported.position, truth[-1 - 1])  # two periods (0.4 s) ago
    noisy = World(Scenario.from_dict(_document(faults={'odometry_noise_std_m': 0.05})), seed=0)
    errors = np.array([noisy.odometry().position - noisy.uav_state().position
                       for _ in range(400)])
    assert np.std(errors) == pytest.approx(0.05, rel=0.15)


def test_command_latency_adds_to_the_model():
    world = World(Scenario.from_dict(_document(faults={'command_latency_s': 0.1})), seed=0)
    assert world.uav.config.command_latency_s == pytest.approx(0.05 + 0.1)


def test_without_faults_the_sensors_are_the_perfect_ones():
    world, twin = (World(Scenario.from_dict(_document()), seed=0) for _ in range(2))
    for each in (world, twin):
        each.step(np.array([1.0, 0.0, 0.0]), TS)
    assert np.array_equal(world.odometry().position, world.uav_state().position)
    assert np.array_equal(world.poll_scans()[0].points, twin.lidar_scan().points)


def test_the_degraded_preset_is_the_issue_case():
    degraded = FAULT_PRESETS['degraded']
    assert (degraded.lidar_drop_probability, degraded.scan_latency_s,
            degraded.odometry_noise_std_m) == (0.3, 0.1, 0.05)
    metrics = evaluate(Scenario.from_dict(_document(faults=degraded.to_dict())),
                       seed=0).metrics
    assert metrics['steps'] > 0  # flies


def test_the_oracle_is_the_true_future():
    scenario = Scenario.from_dict(_document())
    world = World(scenario, seed=0)
    predictions = oracle_predictions(world, 0.0, TS, 15, None, 20.0)
    assert len(predictions) == 1 and predictions[0].radius == 0.5
    expected = np.array([[4.0, 3.0 - 0.5 * TS * k, 2.0] for k in range(16)])
    assert np.allclose(predictions[0].positions, expected)
    detections = truth_detections(world, 20.0)
    assert np.allclose(detections.centres, [[4.0, 3.0, 2.0]])
    assert truth_detections(world, 1.0).radii.size == 0  # beyond the range


@pytest.mark.parametrize('predictor, perception', [('oracle', 'truth'), ('oracle', 'lidar'),
                                                   ('static', 'truth')])
def test_the_references_fly_head_on(predictor, perception):
    metrics = evaluate(HEAD_ON, seed=0, predictor=predictor, perception=perception).metrics
    assert metrics['reached_goal'] and metrics['collisions'] == 0


@pytest.mark.parametrize('change, key', [
    ({'uav': {'start': [4.0, 3.0, 2.0], 'goal': [8.0, 0.0, 2.0], 'radius': 0.3,
              'goal_tolerance_m': 0.3}}, 'uav.start'),
    ({'uav': {'start': [0.0, 0.0, 0.1], 'goal': [8.0, 0.0, 2.0], 'radius': 0.3,
              'goal_tolerance_m': 0.3}}, 'uav.start'),
    ({'uav': {'start': [0.0, 0.0, 2.0], 'goal': [1.0e9, 0.0, 2.0], 'radius': 0.3,
              'goal_tolerance_m': 0.3}}, 'uav.goal'),
    ({'lidar': {'channels': 100000, 'horizontal_samples': 1000000}}, 'lidar.horizontal_samples'),
    ({'obstacles': [{'shape': 'sphere', 'radius': 0.5,
                     'motion': {'type': 'circle', 'center': [4, 0, 2], 'radius': 2.0,
                                'speed': 1.0e6}}]}, 'obstacles[0].motion.speed'),
    ({'faults': {'lidar_drop_probability': 1.5}}, 'faults.lidar_drop_probability'),
    ({'faults': {'frame_drops': 0.1}}, 'faults.frame_drops'),
    ({'wind': {'mean': [1.0e6, 0.0, 0.0]}}, 'wind.mean'),
    ({'duration_s': 1.0e12}, 'duration_s'),
])
def test_bad_scenarios_name_the_key(change, key):
    with pytest.raises(ValueError, match=f'^{re.escape(key)}'):
        Scenario.from_dict(_document(**change))


def test_a_goal_in_a_static_obstacle_is_refused():
    obstacle = {'shape': 'sphere', 'radius': 1.0,
                'motion': {'type': 'static', 'position': [8.0, 0.0, 2.0]}}
    with pytest.raises(ValueError, match='^uav.goal'):
        Scenario.from_dict(_document(obstacles=[obstacle]))


def _write(tmp_path, document, name='scenario.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.mark.parametrize('extra, key', [
    (['--seed', '-1'], '--seed'),
    (['--json', '/nonexistent-folder/x.json'], '--json'),
])
def test_bad_evaluator_arguments_exit_2(tmp_path, capsys, extra, key):
    path = _write(tmp_path, _document())
    with pytest.raises(SystemExit) as stop:
        code = main([str(path), *extra])
        raise SystemExit(code)
    assert stop.value.code == 2
    assert key in capsys.readouterr().err


def test_an_unwritable_plots_folder_a_foreign_ts_and_bad_params_exit_2(tmp_path, capsys):
    path = _write(tmp_path, _document())
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert main([str(path), '--plots', str(blocker / 'plots')]) == 2
    assert '--plots' in capsys.readouterr().err
    assert main([str(_write(tmp_path, _document(ts=0.1), 'fast.yaml'))]) == 2
    assert 'ts:' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text('koopman_mpc: [')
    assert main([str(path), '--params', str(bad)]) == 2
    assert '--params' in capsys.readouterr().err


def test_fault_spec_round_trips():
    spec = FaultSpec(scan_latency_s=0.1, odometry_noise_std_m=0.05)
    assert FaultSpec.from_dict(spec.to_dict()) == spec
    assert spec.any and not FaultSpec().any


def test_the_evaluator_honours_the_rate_and_config_replace_keeps_working():
    configs = load_configs()
    slow = evaluate(Scenario.from_dict(_document(lidar={'rate_hz': 1.0})), seed=0,
                    configs=replace(configs)).log
    fast = evaluate(Scenario.from_dict(_document()), seed=0, configs=configs).log
    assert len(slow.times_s) > 0 and len(fast.times_s) > 0
    assert not np.allclose(np.asarray(slow.positions[:20]), np.asarray(fast.positions[:20]))
