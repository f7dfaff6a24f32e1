"""
Multi-process launcher: the node graph as ``ros2 launch`` would start it, without ``launch``.

``python -m koopman_nav.launch [--scenario FILE] [--lockstep] [--record FILE] [--vehicle sim|px4]
...`` (``--help`` lists every option) starts each node as its own process (``python -m
koopman_nav.nodes.<node> --ros-args ...``, what ``ros2 run`` takes), forwards its output with a
``[node]`` prefix, prints a progress line, and stops every node (SIGINT, SIGTERM, SIGKILL) on
Ctrl-C or when the mission ends (``/sim/mission``), a node dies or ``--timeout`` passes. It
prints a summary (outcome, clearance, cycle times, end-to-end latency and each node's share,
from ``/diagnostics``) and exits 0 when the goal was reached without a collision, 1 on any other
outcome, 2 on bad arguments, 130 on Ctrl-C. ``--record FILE`` writes JSON lines
(:func:`read_record`, :func:`record_figures`), ``--record FILE.mcap`` a ROS 2 MCAP of every
topic (docs/recording.md). The options and the launcher's timings: docs/design/launcher.md.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import math
import os
from pathlib import Path
import re
import signal
import sys
import threading
import time
from typing import Any, TextIO

from koopman_nav.evaluator.configs import load_configs
from koopman_nav.mission_outcome import EXIT_USAGE, format_progress, format_summary, Outcome
from koopman_nav.mission_record import read_record, record_figures
from koopman_nav.nodes.topics import TF_REMAPPINGS
from koopman_nav.pipeline import PREDICTORS
from koopman_nav.processes import (child_environment, NodeCommand, NodeProcess, PACKAGE_ROOT,
                                   STOP_GRACE_S)
from koopman_nav.sim import load_scenario, Scenario

DEFAULT_PARAMETERS = PACKAGE_ROOT / 'config' / 'koopman_nav.yaml'
DEFAULT_SCENARIO = PACKAGE_ROOT / 'config' / 'scenarios' / 'paper_three_movers.yaml'
NODE_MODULES = {  # node name: module whose main() runs it (the console entry's target)
    'simulator': 'koopman_nav.nodes.simulator_node',
    'perception_module': 'koopman_nav.nodes.perception_node',
    'obstacle_tracker': 'koopman_nav.nodes.tracker_node',
    'koopman_mpc': 'koopman_nav.nodes.koopman_mpc_node',
    'px4_bridge': 'koopman_nav.nodes.px4_bridge_node',
}
SIM_NODES = ('simulator', 'perception_module', 'obstacle_tracker', 'koopman_mpc')
PX4_NODES = SIM_NODES + ('px4_bridge',)
VEHICLES = ('sim', 'px4')

# Why these timings: docs/design/launcher.md, "Timings".
STARTUP_ALLOWANCE_S = 60.0  # [s] wall time for the processes to start and discover each other
LOCKSTEP_PERIOD_BOUND_S = 1.0  # [s] a lockstep period waits at most this (lockstep_timeout_s)
BRIDGE_STOP_GRACE_S = 10.0  # [s] px4_bridge's stop grace (it waits for PX4 to confirm Hold)
# px4_bridge states that end the mission: (outcome, what the bridge did)
BRIDGE_END_STATES = {'failed': ('vehicle_failed', 'failed'),
                     'link_lost': ('vehicle_lost', 'lost the vehicle')}
NAMESPACE_PATTERN = re.compile(r'/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')
REASON_WAIT_S = 1.0  # [s] wait this long for the bridge's reason after its final state
PROGRESS_PERIOD_S = 1.0  # [s] wall time between two progress lines
# [s] after the mission, wait this long for every node's next /diagnostics report (they come
# every DIAGNOSTICS_PERIOD_S = 1 s, koopman_nav.nodes.common)
REPORT_WAIT_S = 2.0
SPIN_PERIOD_S = 0.05  # [s] the monitor's spin timeout (how fast it notices an ended mission)
FIRST_DOMAIN, DOMAIN_SPAN = 10, 90  # a free ROS domain: 10..99 (Fast DDS ports need <= 101)


def node_commands(scenario_path: Path, scenario: Scenario, *, params: Path,
                  lockstep: bool = False, vehicle: str = 'sim', seed: int | None = None,
                  predictor: str | None = None, namespace: str = '',
                  python: str = sys.executable) -> list[NodeCommand]:
    """
    Return the processes of the mission, each with the ``--ros-args`` ros2 launch would pass.

    Every node reads ``params`` (the one parameter file); the launcher adds only what the
    scenario fixes (the goal, the scenario file, the seed), the mode (lockstep, vehicle) and
    the namespace the whole graph lives in ('' = the root).
    """
    goal = '[' + ', '.join(repr(float(c)) for c in scenario.uav.goal) + ']'  # DOUBLE_ARRAY
    names = PX4_NODES if vehicle == 'px4' else SIM_NODES
    commands = []
    for name in names:
        overrides = []
        if lockstep:
            overrides.append('use_sim_time:=true')
        if name == 'simulator':
            overrides += [f'scenario:={scenario_path}', f'lockstep:={str(lockstep).lower()}',
                          f"vehicle:={'external' if vehicle == 'px4' else 'sim'}"]
            if seed is not None:
                overrides.append(f'seed:={int(seed)}')
        if name in ('koopman_mpc', 'px4_bridge'):
            overrides.append(f'goal:={goal}')
        if name == 'px4_bridge':  # take off to the scenario's start altitude in map
            overrides.append(f'bridge.takeoff_altitude_m:={float(scenario.uav.start[2])!r}')
        if name == 'koopman_mpc' and predictor is not None:
            overrides.append(f'pipeline.predictor:={predictor}')
        argv = [python, '-m', NODE_MODULES[name], '--ros-args', '-r', f'__node:={name}']
        if namespace:
            argv += ['-r', f'__ns:={namespace}']
        argv += ['--params-file', str(params)]
        for override in overrides:
            argv += ['-p', override]
        for source, target in TF_REMAPPINGS:  # the transform tree moves with the namespace
            argv += ['-r', f'{source}:={target}']
        commands.append(NodeCommand(name, argv))
    return commands


def run_mission(commands: Sequence[NodeCommand], *, timeout_s: float,
                record_path: Path | None = None, out: TextIO = sys.stdout,
                progress_period_s: float = PROGRESS_PERIOD_S, namespace: str = '',
                record_metadata: dict[str, Any] | None = None) -> Outcome:
    """
    Start ``commands``, watch the mission until it ends, stop every node; the outcome.

    A ``record_path`` ending in ``.mcap`` records the graph's topics as a ROS 2 MCAP (with
    ``record_metadata``, e.g. the goal, in its ``koopman_nav`` metadata) until the nodes stop;
    any other path gets the JSON lines.
    """
    lock = threading.Lock()
    bag = None
    if record_path is not None and record_path.suffix == '.mcap':
        from koopman_nav.nodes import mcap_io
        bag = mcap_io.McapRecorder(record_path, metadata=record_metadata)
        record = None
    else:
        record = record_path.open('w', encoding='utf-8') if record_path else None
    from koopman_nav.nodes.mission_monitor import MissionMonitor  # rclpy: only here

    monitor = MissionMonitor(record, namespace)
    if bag is not None:
        mcap_io.subscribe_all(monitor.node, bag)
    processes: list[NodeProcess] = []
    interrupted = threading.Event()
    previous_handlers = {sig: signal.signal(sig, lambda *_: interrupted.set())
                         for sig in (signal.SIGINT, signal.SIGTERM)}

    def say(text: str) -> None:
        with lock:
            out.write(f'[launch] {text}\n')
            out.flush()

    outcome = None
    end_seen: list[float] = []

    def bridge_end_seen(now: float) -> float:
        """When the bridge's final state was first seen (its reason comes on another topic)."""
        if not end_seen:
            end_seen.append(now)
        return end_seen[0]

    try:
        env = child_environment()
        for command in commands:
            processes.append(NodeProcess(command, env, out, lock))
            say(f'started {command.name} (pid {processes[-1].process.pid})')
        start = time.monotonic()
        next_progress = start + progress_period_s
        while outcome is None:
            monitor.spin_once(SPIN_PERIOD_S)
            now = time.monotonic()
            status = monitor.status
            if interrupted.is_set():
                outcome = Outcome('interrupted', status, detail='Ctrl-C or SIGTERM')
            elif status is not None and status.finished:
                outcome = Outcome(status.outcome, status)
            elif monitor.bridge_state in BRIDGE_END_STATES and (
                    monitor.bridge_failure or now - bridge_end_seen(now) > REASON_WAIT_S):
                reason, what = BRIDGE_END_STATES[monitor.bridge_state]
                outcome = Outcome(reason, status, detail=f'px4_bridge {what}: '
                                  + (monitor.bridge_failure or 'see its log'))
            elif (dead := [p for p in processes if p.returncode() is not None]):
                outcome = Outcome('node_exited', status, detail=', '.join(
                    f'{p.name} exited with status {p.returncode()}' for p in dead))
            elif now - start > timeout_s:
                reason = 'timeout' if status is not None else 'no_status'
                outcome = Outcome(reason, status, detail=f'{timeout_s:.0f} s of wall time')
            elif now >= next_progress:
                next_progress += progress_period_s
                say(format_progress(status) if status is not None
                    else 'waiting for the simulator...')
        if outcome.reason != 'interrupted':  # every node's report of the whole mission
            monitor.cycle_ms.clear()
            monitor.timings_ms.clear()
            deadline = time.monotonic() + REPORT_WAIT_S
            while (time.monotonic() < deadline
                   and not {c.name for c in commands} <= set(monitor.cycle_ms)):
                monitor.spin_once(SPIN_PERIOD_S)
        outcome.cycle_ms = dict(monitor.cycle_ms)
        outcome.timings_ms = dict(monitor.timings_ms)
    finally:
        # All at once, the bridge first: it hands PX4 over (Hold or Land) while it exits.
        ordered = sorted(processes, key=lambda p: p.name != 'px4_bridge')
        for process in ordered:
            process.interrupt()
        for process in ordered:
            grace_s = BRIDGE_STOP_GRACE_S if process.name == 'px4_bridge' else STOP_GRACE_S
            status_code = process.stop(grace_s)
            say(f'stopped {process.name} (exit status {status_code})')
        monitor.close()
        if record is not None:
            record.close()
        if bag is not None:
            bag.close()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
    return outcome


# --- command line -------------------------------------------------------------------------------

def default_timeout_s(scenario: Scenario, lockstep: bool, real_time_factor: float = 1.0
                      ) -> float:
    """Wall time after which a launch gives up: the mission at its slowest plus start-up."""
    if lockstep:
        periods = math.ceil(scenario.duration_s / scenario.ts)
        return periods * LOCKSTEP_PERIOD_BOUND_S + STARTUP_ALLOWANCE_S
    return scenario.duration_s / real_time_factor + STARTUP_ALLOWANCE_S


def isolate_dds(environ=os.environ) -> None:
    """
    Keep DDS on loopback, in a domain of its own, unless the caller chose them.

    This process (the monitor) and every node then meet only each other.
    """
    environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % DOMAIN_SPAN + FIRST_DOMAIN))


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    isolate_dds()
    parser = argparse.ArgumentParser(prog='python -m koopman_nav.launch',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--scenario', default=str(DEFAULT_SCENARIO),
                        help='scenario YAML (default: the paper mission, %(default)s)')
    parser.add_argument('--lockstep', action='store_true',
                        help='advance the world one period per command, nodes on /clock')
    parser.add_argument('--record', metavar='FILE',
                        help='write the mission as JSON lines, or as a ROS 2 MCAP of every '
                             'topic when FILE ends in .mcap')
    parser.add_argument('--vehicle', choices=VEHICLES, default='sim',
                        help="'sim' (simulated UAV) or 'px4' (px4_bridge to PX4 SITL/real)")
    parser.add_argument('--seed', type=int, default=None,
                        help="seed of the world's random streams (default: the scenario's)")
    parser.add_argument('--predictor', choices=PREDICTORS, default=None,
                        help='obstacle predictor of koopman_mpc (default: the parameter file)')
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS),
                        help='ROS 2 parameter file of every node (default: %(default)s)')
    parser.add_argument('--timeout', type=float, default=None, metavar='S',
                        help='wall-clock limit [s] (default: the mission duration at its '
                             'slowest plus start-up)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='ROS namespace of the whole graph, e.g. /uav1 (default: none)')
    parser.add_argument('--summary-json', metavar='FILE', help='also write the outcome as JSON')
    parser.add_argument('--figures', metavar='DIR',
                        help="write the mission figures (the paper's Figs. 6-8) from the record "
                             '(with --record, or a record kept in DIR)')
    args = parser.parse_args(argv)
    if args.vehicle == 'px4' and args.lockstep:
        parser.error('--lockstep needs the simulated vehicle (PX4 runs in real time)')
    try:
        scenario_path = Path(args.scenario).resolve()
        scenario = load_scenario(scenario_path)
        params = Path(args.params).resolve()
        if not params.is_file():
            raise ValueError(f'{params}: no such parameter file')
    except (OSError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return EXIT_USAGE
    namespace = args.namespace.strip()
    if namespace and not NAMESPACE_PATTERN.fullmatch(namespace):
        print(f'error: --namespace: {namespace!r} is not a ROS namespace (letters, digits, '
              f'_ and / separated names, e.g. /uav1)', file=sys.stderr)
        return EXIT_USAGE
    if namespace and not namespace.startswith('/'):
        namespace = '/' + namespace
    commands = node_commands(scenario_path, scenario, params=params, lockstep=args.lockstep,
                             vehicle=args.vehicle, seed=args.seed, predictor=args.predictor,
                             namespace=namespace)
    timeout_s = args.timeout or default_timeout_s(scenario, args.lockstep)
    record_path = Path(args.record) if args.record else None
    if args.figures and record_path is None:
        record_path = Path(args.figures) / 'record.jsonl'
    if record_path is not None:
        record_path.parent.mkdir(parents=True, exist_ok=True)
    outcome = run_mission(commands, timeout_s=timeout_s, record_path=record_path,
                          namespace=namespace,
                          record_metadata={'goal': [float(c) for c in scenario.uav.goal],
                                           'scenario': str(scenario_path), 'seed': args.seed,
                                           'params': str(params), 'vehicle': args.vehicle,
                                           'lockstep': args.lockstep, 'namespace': namespace})
    for line in format_summary(outcome):
        print(f'[launch] {line}', flush=True)
    if args.figures:
        try:
            flown = load_configs(params)  # the margin drawn is the one the mission flew with
            for path in record_figures(read_record(record_path), scenario, args.figures,
                                       mpc=flown.mpc):
                print(f'[launch] wrote {path}', flush=True)
        except ValueError as error:
            print(f'[launch] no figures: {error}', flush=True)
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(outcome.summary()) + '\n',
                                           encoding='utf-8')
    return outcome.exit_status()


if __name__ == '__main__':
    sys.exit(main())
