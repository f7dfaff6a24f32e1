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
from dataclasses import dataclass, field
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

from koopman_nav.pipeline import PREDICTORS
from koopman_nav.processes import (child_environment, NodeCommand, NodeProcess, PACKAGE_ROOT,
                                   STOP_GRACE_S)
from koopman_nav.sim import load_scenario, MissionStatus, Scenario
import numpy as np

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

EXIT_SUCCESS, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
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
# The timing series of /diagnostics (koopman_nav.nodes.common.CycleTimes.record): the node
# that measures the end-to-end latency and the names of the series.
LATENCY_NODE, LATENCY_SERIES, SHARE_SERIES, STAGE_PREFIX = ('koopman_mpc', 'latency', 'share',
                                                            'stage.')
CPU_SERIES = 'cpu'  # the cycles' CPU time (koopman_nav.nodes.common.CPU_SERIES)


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
        commands.append(NodeCommand(name, argv))
    return commands


def format_progress(status: MissionStatus) -> str:
    """One progress line: mission time, distance to the goal, clearance now and minimum."""
    clearance = ('none in view' if not math.isfinite(status.clearance_m)
                 else f'{status.clearance_m:.2f} m (min {status.min_clearance_m:.2f} m)')
    return (f't {status.time_s:6.1f} s | to goal {status.distance_to_goal_m:6.2f} m | '
            f'nearest clearance {clearance}')


@dataclass
class Outcome:
    """
    How the launch ended.

    ``reason``: 'goal_reached', 'collision', 'time_limit' (the mission's), 'vehicle_lost'
    (its telemetry stopped), 'vehicle_failed' (px4_bridge gave up: a refused command, PX4 left
    OFFBOARD), 'node_exited', 'timeout' (wall clock), 'no_status' (the simulator never
    reported) or 'interrupted';
    ``status``: the last mission status; ``cycle_ms``: node -> {count, p50_ms, p99_ms, max_ms};
    ``detail``: a sentence on what happened; ``timings_ms``: node -> series -> {count, p50_ms,
    p95_ms, p99_ms, max_ms}, the nodes' other timings from ``/diagnostics``: koopman_mpc's
    ``latency`` (the end-to-end latency, a scan's stamp to the command planned from it), every
    node's ``share`` of it, the stages of its cycle (``stage.<stage>``) and the cycles' CPU
    time (``cpu``).
    """

    reason: str
    status: MissionStatus | None = None
    cycle_ms: dict[str, dict[str, float]] = field(default_factory=dict)
    detail: str = ''
    timings_ms: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Whether the goal was reached without a collision."""
        return (self.reason == 'goal_reached' and self.status is not None
                and self.status.collisions == 0)

    def exit_status(self) -> int:
        """Return the exit status: 0 success, 130 interrupted, 1 otherwise."""
        if self.success:
            return EXIT_SUCCESS
        return EXIT_INTERRUPTED if self.reason == 'interrupted' else EXIT_FAILURE

    def summary(self) -> dict[str, Any]:
        """Return the outcome as a JSON-ready object."""
        status = self.status

        def finite(value: float) -> float | None:
            return float(value) if math.isfinite(value) else None

        return {
            'outcome': self.reason,
            'reached_goal': self.reason == 'goal_reached',
            'time_to_goal_s': status.time_s if self.reason == 'goal_reached' else None,
            'mission_time_s': None if status is None else status.time_s,
            'min_clearance_m': None if status is None else finite(status.min_clearance_m),
            'collisions': None if status is None else status.collisions,
            'cycle_ms': self.cycle_ms,
            'latency_ms': self.timings_ms.get(LATENCY_NODE, {}).get(LATENCY_SERIES),
            'cycle_cpu_ms': {node: series[CPU_SERIES]
                             for node, series in sorted(self.timings_ms.items())
                             if CPU_SERIES in series},
            'latency_share_ms': {node: series[SHARE_SERIES]
                                 for node, series in sorted(self.timings_ms.items())
                                 if SHARE_SERIES in series},
            'stage_ms': {node: {name[len(STAGE_PREFIX):]: figures
                                for name, figures in series.items()
                                if name.startswith(STAGE_PREFIX)}
                         for node, series in sorted(self.timings_ms.items())},
            'detail': self.detail,
        }


def format_summary(outcome: Outcome) -> list[str]:
    """
    Return the closing lines of a launch.

    Outcome, time to goal, minimum clearance, collisions, the end-to-end latency and each
    node's share, cycle times, the stages of every node's cycle.
    """
    data = outcome.summary()
    lines = [f"outcome: {data['outcome']}" + (f" ({data['detail']})" if data['detail'] else '')]
    if data['time_to_goal_s'] is not None:
        lines.append(f"time to goal: {data['time_to_goal_s']:.1f} s")
    if data['mission_time_s'] is not None:
        clearance = data['min_clearance_m']
        lines.append(f"mission time: {data['mission_time_s']:.1f} s; minimum clearance: "
                     + ('no obstacle' if clearance is None else f'{clearance:.3f} m')
                     + f"; collisions: {data['collisions']}")
    latency = data['latency_ms']
    if latency is None or not latency['count']:
        lines.append('end-to-end latency (scan stamp -> /cmd_vel): not measured')
    else:
        lines.append(f'end-to-end latency (scan stamp -> /cmd_vel): p50 {latency["p50_ms"]:.2f} '
                     f'ms, p95 {latency["p95_ms"]:.2f} ms, max {latency["max_ms"]:.2f} ms over '
                     f'{latency["count"]:.0f} scans')
    for name, figures in data['latency_share_ms'].items():
        if figures['count']:
            lines.append(f'latency share {name}: p50 {figures["p50_ms"]:.2f} ms, p95 '
                         f'{figures["p95_ms"]:.2f} ms, max {figures["max_ms"]:.2f} ms')
    for name, figures in sorted(data['cycle_ms'].items()):
        if not figures['count']:
            lines.append(f'cycle {name}: no cycle yet')
            continue
        lines.append(f'cycle {name}: p50 {figures["p50_ms"]:.2f} ms, p99 '
                     f'{figures["p99_ms"]:.2f} ms, max {figures["max_ms"]:.2f} ms over '
                     f'{figures["count"]:.0f} cycles')
    for name, figures in data['cycle_cpu_ms'].items():
        if figures['count']:
            lines.append(f'cycle cpu {name}: p50 {figures["p50_ms"]:.2f} ms, p99 '
                         f'{figures["p99_ms"]:.2f} ms, max {figures["max_ms"]:.2f} ms')
    for name, stages in data['stage_ms'].items():
        if stages:
            lines.append(f'stages {name} (p50 / p99 ms): ' + ', '.join(
                f'{stage} {figures["p50_ms"]:.2f} / {figures["p99_ms"]:.2f}'
                for stage, figures in stages.items() if figures['count']))
    return lines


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


# --- the record ---------------------------------------------------------------------------------

def read_record(path: str | Path) -> list[dict[str, Any]]:
    """
    Return the lines of a ``--record`` file as dicts (a truncated last line is skipped).

    Of an ``.mcap``, the same rows from its recorded topics.
    """
    if Path(path).suffix == '.mcap':
        from koopman_nav.nodes.mcap_io import mission_rows
        return mission_rows(path)
    rows = []
    for line in Path(path).read_text(encoding='utf-8').splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def record_figures(record: Sequence[dict[str, Any]], scenario: Scenario,
                   directory: str | Path) -> list[Path]:
    """
    Draw the mission figures of a ``--record`` through the evaluator's plotting.

    3D trajectory, distance to the nearest obstacle, top view with predicted paths.
    """
    from koopman_nav.evaluate import Evaluation, LoopConfigs, RunLog, write_plots
    from koopman_nav.pipeline import TrackPrediction

    rows = [row for row in record if row.get('obstacles')]
    if not rows:
        raise ValueError('the record holds no mission report with obstacles')
    count = min(len(row['obstacles']) for row in rows)
    log = RunLog(truth_radii=np.array([o[3] for o in rows[0]['obstacles'][:count]]))
    for row in rows:
        obstacles = np.asarray(row['obstacles'][:count], dtype=np.float64)
        position = np.asarray(row['position'], dtype=np.float64)
        log.positions.append(position)
        log.truth_centres.append(obstacles[:, :3])
        log.clearances.append(np.linalg.norm(obstacles[:, :3] - position, axis=1)
                              - obstacles[:, 3] - scenario.uav.radius)
    for row in rows[:-1]:
        log.times_s.append(row['time_s'])
        log.predictions.append([TrackPrediction(index, np.asarray(path, dtype=np.float64), 0.0)
                                for index, path in enumerate(row['predictions'] or [])
                                if len(path) > 1])
    evaluation = Evaluation(metrics={}, log=log, scenario=scenario, configs=LoopConfigs(),
                            seed=scenario.seed or 0)
    return write_plots(evaluation, directory)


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
                                     description=__doc__.splitlines()[0])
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
            for path in record_figures(read_record(record_path), scenario, args.figures):
                print(f'[launch] wrote {path}', flush=True)
        except ValueError as error:
            print(f'[launch] no figures: {error}', flush=True)
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(outcome.summary()) + '\n',
                                           encoding='utf-8')
    return outcome.exit_status()


if __name__ == '__main__':
    sys.exit(main())
