"""
The Monte Carlo benchmark.

The mission generator, the isolated runs, the attribution, the command line, and Dask giving
the same results as local processes.
"""

from __future__ import annotations

import os
import threading

from koopman_nav.bench import missions
from koopman_nav.bench import monte_carlo as mc
from koopman_nav.sim import Scenario, World
import numpy as np
import pytest
import yaml

# Closed-loop missions and benchmarks run through the headless evaluator.
pytestmark = pytest.mark.integration

SMALL_GENERATOR = {  # short missions with few movers: fast runs for the tests
    'distance_m': [7.0, 8.0], 'movers': [1, 2], 'crossing_fraction': [0.4, 0.6],
    'duration_per_metre_s': 1.5, 'duration_extra_s': 4.0, 'keep_clear_m': 1.0}


@pytest.fixture()
def small_config(tmp_path):
    path = tmp_path / 'mc.yaml'
    path.write_text(yaml.safe_dump({'generator': SMALL_GENERATOR,
                                    'runner': {'mission_timeout_s': 600.0}}))
    return path


def test_missions_are_reproducible_within_the_ranges_and_load():
    config = mc.GeneratorConfig()
    for index in range(12):
        document = mc.generate_mission(5, index, config)
        assert document == mc.generate_mission(5, index, config)
        scenario = Scenario.from_dict(document)
        start, goal = np.array(scenario.uav.start), np.array(scenario.uav.goal)
        assert 20.0 <= np.linalg.norm((goal - start)[:2]) <= 30.0
        assert 3 <= len(scenario.obstacles) <= 10
        for obstacle in scenario.obstacles:
            assert obstacle.shape == 'sphere' and 0.3 <= obstacle.radius <= 0.8
        speeds = mc.mission_features(document)
        assert 0.3 - 1e-9 <= speeds['max_speed_m_s'] <= 2.0 + 1e-9
    assert mc.generate_mission(5, 0) != mc.generate_mission(6, 0)


def test_every_mover_crosses_the_line_and_keeps_clear_of_start_and_goal():
    config = mc.GeneratorConfig()
    document = mc.generate_mission(3, 1, config)
    scenario = Scenario.from_dict(document)
    world = World(scenario, seed=document['seed'])
    times = np.arange(0.0, scenario.duration_s, config.check_step_s)
    start, goal = np.array(scenario.uav.start), np.array(scenario.uav.goal)
    for index in range(len(scenario.obstacles)):
        assert missions._mover_ok(world, index, config, start, goal, times)
    centres = world.obstacles_future(times)
    ends = np.minimum(np.linalg.norm(centres - start, axis=2),
                      np.linalg.norm(centres - goal, axis=2))
    assert ends.min() - 0.8 >= config.keep_clear_m


def _hang(task):
    threading.Event().wait()  # blocks forever: the parent's limit must end it


def _die(task):
    os._exit(3)


def _raise(task):
    raise RuntimeError('boom')


@pytest.mark.parametrize('target, status', [(_hang, 'hung'), (_die, 'crashed'),
                                            (_raise, 'crashed')])
def test_a_hung_or_crashed_run_is_recorded(monkeypatch, target, status):
    monkeypatch.setattr(mc, 'run_task', target)
    task = mc.Task(7, {}, 'koopman', timeout_s=1.0)
    record = mc.run_isolated(task)
    assert record['status'] == status and record['index'] == 7
    assert record['success'] is False and record['failure'] == {'kind': status}
    assert record['error']


def _run(success, kind=None, tracked=True, error=0.0):
    failure = None if success else {'kind': kind, 'tracked': tracked,
                                    'prediction_error_m': error, 'margin_m': 0.3}
    return {'success': success, 'failure': failure}


def test_the_attribution_follows_the_references():
    ok = _run(True)
    hit = _run(False, 'collision', error=1.0)
    assert mc.attribute({'koopman': ok, 'oracle': ok, 'oracle_truth': ok}, 'koopman') is None
    assert mc.attribute({'koopman': hit, 'oracle': hit, 'oracle_truth': hit},
                        'koopman') == 'infeasible'
    assert mc.attribute({'koopman': hit, 'oracle': hit, 'oracle_truth': ok},
                        'koopman') == 'perception/tracking'
    assert mc.attribute({'koopman': hit, 'oracle': ok, 'oracle_truth': ok},
                        'koopman') == 'prediction'
    untracked = _run(False, 'collision', tracked=False, error=None)
    assert mc.attribute({'koopman': untracked, 'oracle': ok, 'oracle_truth': ok},
                        'koopman') == 'perception/tracking'
    good_prediction = _run(False, 'collision', error=0.1)
    timeout = _run(False, 'timeout')
    for run in (good_prediction, timeout):
        assert mc.attribute({'koopman': run, 'oracle': ok, 'oracle_truth': ok},
                            'koopman') == 'planner'
    assert mc.attribute({'koopman': hit}, 'koopman') is None  # no references: no category


@pytest.mark.parametrize('arguments, key', [
    (['--count', '2', '--seed', '-1'], '--seed'),
    (['--count', '0'], '--count'),
    (['--count', '2', '--jobs', '0'], '--jobs'),
    (['--count', '2', '--faults', 'bogus'], '--faults'),
    (['--count', '2', '--predictors', 'bogus'], '--predictors'),
])
def test_bad_arguments_exit_2_naming_the_option(capsys, arguments, key):
    with pytest.raises(SystemExit) as stop:
        mc.main(arguments)
    assert stop.value.code == 2
    assert key in capsys.readouterr().err


def test_bad_files_exit_2_before_any_run(tmp_path, capsys):
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert mc.main(['--count', '1', '--out', str(blocker / 'out')]) == 2
    assert '--out' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text('a: [')
    assert mc.main(['--count', '1', '--params', str(bad)]) == 2
    assert '--params' in capsys.readouterr().err


def _outcomes(missions):
    return [{variant: {key: run.get(key) for key in mc.OUTCOME_KEYS}
             for variant, run in mission['runs'].items()} for mission in missions]


def test_dask_gives_the_results_of_local_processes(small_config, tmp_path):
    from dask.distributed import Client, LocalCluster

    variants = ['static', 'oracle', 'oracle_truth']
    local = mc.run_benchmark(2, 11, variants, jobs=2, config_path=small_config,
                             out=tmp_path / 'local', progress=False)
    # In-process cluster (processes=False: in-process comms, nothing leaves this host).
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=None) as cluster, \
            Client(cluster) as client:
        remote = mc.run_benchmark(2, 11, variants, config_path=small_config,
                                  dask_scheduler=client, progress=False)
    assert _outcomes(local) == _outcomes(remote)
    assert all(run['status'] == 'ok' for m in local for run in m['runs'].values())
    out = tmp_path / 'local'
    for name in ('runs.jsonl', 'missions.jsonl', 'summary.md', 'success_vs_movers.png',
                 'success_vs_speed.png', 'clearance_hist.png'):
        assert (out / name).is_file(), name
    assert len((out / 'missions.jsonl').read_text().splitlines()) == 2
    assert len((out / 'runs.jsonl').read_text().splitlines()) == 2 * len(variants)
    assert '| oracle_truth |' in (out / 'summary.md').read_text()


def test_a_fault_preset_goes_into_every_mission_and_leaves_the_movers_alone():
    degraded = mc.FAULT_PRESETS['degraded']
    clean = mc.generate_mission(4, 2)
    faulty = mc.generate_mission(4, 2, faults=degraded)
    assert Scenario.from_dict(faulty).faults == degraded
    assert {k: v for k, v in faulty.items() if k != 'faults'} == clean


def test_a_later_unchecked_mover_on_the_start_does_not_break_the_generator():
    """
    Check that seed 3 generates a mission although a mover is drawn on the UAV's start.

    Such a mover used to make the loader refuse the whole document while an earlier mover was
    being checked.
    """
    from koopman_nav.bench.monte_carlo import generate_mission
    from koopman_nav.sim.scenario import Scenario

    for index in range(100):
        Scenario.from_dict(generate_mission(3, index))
