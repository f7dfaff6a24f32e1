"""
The flying system: the node graph in one process, the launcher's processes, the evaluator.

- In-process: simulator + perception_module + obstacle_tracker + koopman_mpc in lockstep fly
  the paper's mission on one executor (sim time).
- Multi-process: ``python -m koopman_nav.launch --lockstep`` flies a short scenario, one
  process a node, and exits 0 with the goal reached.
- The graph and the headless evaluator share the core calls: on the same scenario and seed
  their outcomes agree.
"""

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from ros_helpers import DEADLINE_S

REPO_ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = REPO_ROOT / 'config' / 'scenarios'
PAPER_MISSION = SCENARIOS / 'paper_three_movers.yaml'
SHORT_MISSION = SCENARIOS / 'head_on.yaml'
MISSION_WALL_LIMIT_S = 240.0  # [s] bound on one in-process mission (about 10 s here)
# Tolerances of the graph-evaluator agreement: the graph's pipeline runs a period or two behind
# (messages between processes), the evaluator's in one call; both must reach the goal without
# a collision, at times this close.
TIME_TO_GOAL_AGREEMENT_S = 2.0


def _fly_in_process(context, scenario, seed=None):
    """Fly ``scenario`` with the four nodes on one executor; (mission, commands, cmd times)."""
    from geometry_msgs.msg import Twist
    from koopman_nav import ros_conversions as conv
    from koopman_nav.nodes.koopman_mpc_node import KoopmanMpcNode
    from koopman_nav.nodes.perception_node import PerceptionNode
    from koopman_nav.nodes.qos import COMMAND_QOS
    from koopman_nav.nodes.simulator_node import SimulatorNode
    from koopman_nav.nodes.tracker_node import TrackerNode
    from koopman_nav.parameters import read_node_parameters
    from koopman_nav.sim import load_scenario
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    sim_time = Parameter('use_sim_time', value=True)
    goal = [float(c) for c in load_scenario(scenario).uav.goal]
    simulator_overrides = [Parameter('scenario', value=str(scenario)),
                           Parameter('lockstep', value=True), sim_time]
    if seed is not None:
        simulator_overrides.append(Parameter('seed', value=seed))
    nodes = [SimulatorNode(context=context, parameter_overrides=simulator_overrides),
             PerceptionNode(context=context, parameter_overrides=[sim_time]),
             TrackerNode(context=context, parameter_overrides=[sim_time]),
             KoopmanMpcNode(context=context, parameter_overrides=[
                 sim_time, Parameter('goal', value=goal)])]
    simulator, mpc = nodes[0], nodes[3]
    probe = rclpy.create_node('probe', context=context)
    commands = []  # (sim time [s], command (3,))
    probe.create_subscription(
        Twist, '/cmd_vel',
        lambda msg: commands.append((simulator.world.time_s, conv.twist_to_velocity(msg))),
        COMMAND_QOS)
    executor = SingleThreadedExecutor(context=context)
    for node in nodes + [probe]:
        executor.add_node(node)
    bound = np.asarray(read_node_parameters(REPO_ROOT / 'config' / 'koopman_nav.yaml',
                                            'koopman_mpc')['mpc.max_velocity_m_s'])
    try:
        deadline = time.monotonic() + MISSION_WALL_LIMIT_S
        while not simulator.world.mission().finished:
            assert time.monotonic() < deadline, 'the mission did not end in time'
            executor.spin_once(timeout_sec=0.05)
        mission = simulator.world.mission()
        assert mpc.cycle_times.durations_s, 'koopman_mpc never ran a cycle'
    finally:
        executor.shutdown()
        for node in nodes + [probe]:
            node.destroy_node()
    return mission, commands, bound


@pytest.mark.graph
@pytest.mark.slow
def test_the_graph_flies_the_paper_mission_in_lockstep(context):
    mission, commands, bound = _fly_in_process(context, PAPER_MISSION)
    assert mission.outcome == 'goal_reached', mission
    assert mission.collisions == 0 and mission.min_clearance_m > 0.0
    values = np.array([command for _, command in commands])
    assert np.all(np.isfinite(values))
    assert np.all(np.abs(values) <= bound + 1e-9)
    # /cmd_vel at 5 Hz of sim time: one command per control period, none skipped.
    times = np.array([t for t, _ in commands])
    periods = mission.time_s / 0.2
    assert len(commands) >= 0.9 * periods, (len(commands), periods)
    assert np.max(np.diff(times)) <= 0.4 + 1e-9
    assert np.any(np.abs(values[:, 1]) > 0.1), 'the UAV never swerved: no obstacle seen'


def _launch(args, timeout_s, tmp_path):
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(os.getpid() % 90 + 10)  # the tests' own domain (conftest)
    summary = tmp_path / 'summary.json'
    result = subprocess.run([sys.executable, '-m', 'koopman_nav.launch', *args,
                             '--summary-json', str(summary)],
                            cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                            timeout=timeout_s)
    data = json.loads(summary.read_text()) if summary.is_file() else None
    return result, data


@pytest.mark.process
@pytest.mark.slow
def test_launcher_flies_a_short_mission_in_processes(tmp_path):
    record = tmp_path / 'record.jsonl'
    # under a namespace: the launcher's monitor follows the graph there
    result, summary = _launch(['--scenario', str(SHORT_MISSION), '--lockstep',
                               '--record', str(record), '--timeout', str(4 * DEADLINE_S),
                               '--namespace', '/uav1'],
                              6 * DEADLINE_S, tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    assert summary['outcome'] == 'goal_reached' and summary['collisions'] == 0
    for name in ('simulator', 'perception_module', 'obstacle_tracker', 'koopman_mpc'):
        assert f'started {name} (pid' in output and f'stopped {name} (exit status 0)' in output
        assert f'cycle {name}: p50' in output  # its /diagnostics reached the launcher
    assert '[simulator] [INFO]' in output  # node logs are forwarded with their prefix
    assert '[launch] outcome: goal_reached' in output
    assert 'to goal' in output  # the progress line
    from koopman_nav.launch import read_record
    rows = read_record(record)
    assert rows and rows[-1]['outcome'] == 'goal_reached'
    assert all(np.isfinite(row['position']).all() for row in rows)


@pytest.mark.process
def test_launcher_rejects_a_bad_scenario(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: bad\nduration_s: -1\n')
    result, summary = _launch(['--scenario', str(bad)], DEADLINE_S, tmp_path)
    assert result.returncode == 2 and 'error' in result.stderr and summary is None


@pytest.mark.graph
@pytest.mark.slow
def test_graph_and_evaluator_agree_on_a_mission(context):
    from koopman_nav.evaluate import evaluate

    seed = 1
    mission, _, _ = _fly_in_process(context, PAPER_MISSION, seed=seed)
    headless = evaluate(PAPER_MISSION, seed=seed).metrics
    assert headless['reached_goal'] and mission.outcome == 'goal_reached'
    assert headless['collisions'] == 0 and mission.collisions == 0
    assert math.isclose(headless['time_to_goal_s'], mission.time_s,
                        abs_tol=TIME_TO_GOAL_AGREEMENT_S)


def _free_udp_port():
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


@pytest.mark.process
@pytest.mark.slow
def test_launcher_flies_the_fake_px4_through_px4_bridge(tmp_path):
    """
    Check that --vehicle px4 flies the PX4-like test vehicle through px4_bridge to the goal.

    The vehicle refuses to arm for its first 12 s after boot, like PX4 SITL (longer than the nodes
    take to start on a loaded machine); the bridge takes it through take-off to tracking about 14 s
    after launch, the simulator's world starts then on the vehicle's odometry clock, the mission
    reaches the goal, and at the end the bridge leaves the vehicle in Hold.
    """
    port = _free_udp_port()
    params = tmp_path / 'px4.yaml'
    text = (REPO_ROOT / 'config' / 'koopman_nav.yaml').read_text(encoding='utf-8')
    assert 'udpin:127.0.0.1:14540' in text
    params.write_text(text.replace('udpin:127.0.0.1:14540', f'udpin:127.0.0.1:{port}'))
    vehicle = subprocess.Popen([sys.executable, '-m', 'koopman_nav.mavlink.fake_vehicle',
                                '--local-port', '0', '--remote-port', str(port),
                                '--arming-ready-after', '12'],
                               cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    try:
        result, summary = _launch(['--scenario', str(SHORT_MISSION), '--vehicle', 'px4',
                                   '--params', str(params), '--timeout', str(3 * DEADLINE_S)],
                                  5 * DEADLINE_S, tmp_path)
    finally:
        vehicle.send_signal(signal.SIGINT)
        vehicle_output = vehicle.communicate(timeout=DEADLINE_S)[0]
    output = result.stdout + result.stderr
    assert 'takeoff -> tracking' in output, output[-4000:]
    assert 'TEMPORARILY_REJECTED' in output  # the boot delay was waited out
    assert 'the vehicle is tracking' in output and 'the world starts' in output
    assert 'skipped a scan' not in output, output[-4000:]  # every scan found its pose
    assert summary is not None, output[-3000:]
    assert summary['outcome'] == 'goal_reached', output[-3000:]
    assert summary['collisions'] == 0 and result.returncode == 0
    assert 'px4_bridge' in summary['cycle_ms']
    assert 'exiting -> exited: PX4 confirms AUTO.LOITER' in output, output[-3000:]
    last_status = [line for line in vehicle_output.splitlines() if 'armed=' in line][-1]
    assert 'AUTO.LOITER' in last_status and 'armed=True' in last_status


@pytest.mark.process
@pytest.mark.slow
def test_launcher_exits_at_once_when_px4_bridge_fails(tmp_path):
    """
    Check that the launcher exits 1 at once when px4_bridge fails.

    A vehicle that refuses to arm: px4_bridge reaches 'failed' and the launcher exits 1 with the
    reason, long before its timeout.
    """
    port = _free_udp_port()
    params = tmp_path / 'px4.yaml'
    text = (REPO_ROOT / 'config' / 'koopman_nav.yaml').read_text(encoding='utf-8')
    params.write_text(text.replace('udpin:127.0.0.1:14540', f'udpin:127.0.0.1:{port}'))
    vehicle = subprocess.Popen([sys.executable, '-m', 'koopman_nav.mavlink.fake_vehicle',
                                '--local-port', '0', '--remote-port', str(port), '--ideal',
                                '--arm-rejections', '1000'],
                               cwd=REPO_ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    timeout_s = 5 * DEADLINE_S
    try:
        started = time.monotonic()
        result, summary = _launch(['--scenario', str(SHORT_MISSION), '--vehicle', 'px4',
                                   '--params', str(params), '--timeout', str(timeout_s)],
                                  2 * timeout_s, tmp_path)
        elapsed = time.monotonic() - started
    finally:
        vehicle.terminate()
        vehicle.wait(timeout=DEADLINE_S)
    output = result.stdout + result.stderr
    assert result.returncode == 1, output[-3000:]
    assert summary['outcome'] == 'vehicle_failed', output[-3000:]
    assert 'arm failed after 4 attempts' in summary['detail']
    assert 'MAV_RESULT_DENIED' in summary['detail']
    assert elapsed < timeout_s / 2
