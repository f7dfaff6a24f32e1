"""The launcher's pure parts: the node commands, the progress line, the outcome, the record."""

import json
import math
from pathlib import Path
import sys

from koopman_nav.launch import (default_timeout_s, format_progress, format_summary, node_commands,
                                Outcome, read_record, record_figures)
from koopman_nav.sim import load_scenario, MissionStatus
import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SCENARIO = REPO_ROOT / 'config' / 'scenarios' / 'head_on.yaml'
PARAMS = REPO_ROOT / 'config' / 'koopman_nav.yaml'


def _status(outcome='flying', collisions=0, clearance=1.5):
    return MissionStatus(time_s=4.0, outcome=outcome, distance_to_goal_m=12.25,
                         clearance_m=clearance, min_clearance_m=0.75, collisions=collisions,
                         position=np.array([1.0, 2.0, 3.0]))


def test_node_commands_are_what_ros2_run_would_take():
    scenario = load_scenario(SCENARIO)
    commands = node_commands(SCENARIO, scenario, params=PARAMS, lockstep=True, seed=4,
                             predictor='static')
    assert [c.name for c in commands] == ['simulator', 'perception_module', 'obstacle_tracker',
                                          'koopman_mpc']
    for command in commands:
        assert command.argv[:2] == [sys.executable, '-m']
        assert command.argv[3:7] == ['--ros-args', '-r', f'__node:={command.name}',
                                     '--params-file']
        assert 'use_sim_time:=true' in command.argv
    simulator, mpc = commands[0].argv, commands[3].argv
    assert f'scenario:={SCENARIO}' in simulator and 'seed:=4' in simulator
    assert 'lockstep:=true' in simulator and 'vehicle:=sim' in simulator
    goal = [float(c) for c in scenario.uav.goal]
    assert f'goal:=[{goal[0]!r}, {goal[1]!r}, {goal[2]!r}]' in mpc  # doubles, not integers
    assert 'pipeline.predictor:=static' in mpc
    for command in commands:  # the transform tree moves with a namespace, as in the launch file
        assert command.argv[-4:] == ['-r', '/tf:=tf', '-r', '/tf_static:=tf_static']
    px4 = node_commands(SCENARIO, scenario, params=PARAMS, vehicle='px4')
    assert [c.name for c in px4][-1] == 'px4_bridge'
    assert 'vehicle:=external' in px4[0].argv and 'use_sim_time:=true' not in px4[0].argv


def test_progress_line_and_summary():
    line = format_progress(_status())
    assert 't    4.0 s' in line and 'to goal  12.25 m' in line and '1.50 m (min 0.75 m)' in line
    assert 'none in view' in format_progress(_status(clearance=math.inf))
    outcome = Outcome('goal_reached', _status('goal_reached'),
                      cycle_ms={'koopman_mpc': {'count': 5.0, 'p50_ms': 1.0, 'p99_ms': 2.0,
                                                'max_ms': 3.0}})
    lines = format_summary(outcome)
    assert lines[0] == 'outcome: goal_reached' and 'time to goal: 4.0 s' in lines
    assert any(line.startswith('cycle koopman_mpc: p50 1.00 ms') for line in lines)
    idle = Outcome('interrupted', None, cycle_ms={'obstacle_tracker': {
        'count': 0.0, 'p50_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan}})
    assert format_summary(idle)[-1] == 'cycle obstacle_tracker: no cycle yet'

    assert json.loads(json.dumps(outcome.summary()))['min_clearance_m'] == 0.75


@pytest.mark.parametrize('reason, collisions, status', [
    ('goal_reached', 0, 0), ('goal_reached', 2, 1), ('collision', 1, 1), ('time_limit', 0, 1),
    ('node_exited', 0, 1), ('timeout', 0, 1), ('no_status', 0, 1), ('interrupted', 0, 130)])
def test_exit_status_is_zero_only_for_a_clean_goal(reason, collisions, status):
    outcome = Outcome(reason, None if reason == 'no_status' else _status(
        reason if reason in ('goal_reached', 'collision', 'time_limit') else 'flying',
        collisions))
    assert outcome.exit_status() == status


def test_default_timeout_covers_the_slowest_mission():
    scenario = load_scenario(SCENARIO)
    assert default_timeout_s(scenario, lockstep=False) > scenario.duration_s
    assert default_timeout_s(scenario, lockstep=True) >= scenario.duration_s / scenario.ts


def test_record_reads_back_and_draws_the_figures(tmp_path):
    scenario = load_scenario(SCENARIO)
    rows = []
    for k in range(20):
        t = 0.2 * k
        rows.append({'time_s': t, 'outcome': 'flying', 'position': [t, 0.0, 2.0],
                     'distance_to_goal_m': 20.0 - t, 'clearance_m': 5.0, 'collisions': 0,
                     'command': [1.0, 0.0, 0.0], 'obstacles': [[10.0 - t, 0.0, 2.0, 0.6]],
                     'predictions': [[[10.0 - t - 0.2 * mu, 0.0, 2.0] for mu in range(16)]]})
    path = tmp_path / 'record.jsonl'
    path.write_text('\n'.join(json.dumps(row) for row in rows) + '\n{"truncated": ')
    back = read_record(path)
    assert len(back) == 20 and back[3]['position'] == pytest.approx([0.6, 0.0, 2.0])
    written = record_figures(back, scenario, tmp_path / 'figures')
    assert [p.name for p in written] == ['trajectory_3d.png', 'distance.png',
                                         'avoidance_top.png']
    assert all(p.stat().st_size > 0 for p in written)
    with pytest.raises(ValueError, match='no mission report'):
        record_figures([{'obstacles': None}], scenario, tmp_path)
