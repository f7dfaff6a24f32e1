"""
Offline replay of a recorded flight: perception, tracking, prediction and planning again.

``python -m koopman_nav.replay FILE.mcap [--params FILE] [--predictor NAME] [--goal X Y Z]
[--lidar-topic T] [--odom-topic T] [--cmd-topic T] [--tracks-topic T] [--json FILE]
[--tolerance M_S]`` reads a ROS 2 MCAP recording (``--record FILE.mcap`` of the launcher,
``ros2 bag record -s mcap`` of a real flight), feeds its LiDAR clouds and odometry through the
cores the nodes run, with the parameters of ``config/koopman_nav.yaml`` (or ``--params``), and
prints how the replayed velocity commands compare with the recorded ``cmd_vel``: RMSE per axis,
the largest difference, how many commands. This is how a flight is debugged: change a parameter
or the code, replay, and see where the commands move.

What runs, as the graph runs it (:class:`ReplayCore`):

- perception_module: each cloud with the odometry pose nearest its stamp (within
  ``max_pose_age_s``), :func:`koopman_nav.perception.detect`; the detections pass through the
  float32 cloud of ``obstacles/detections``;
- obstacle_tracker: :class:`koopman_nav.tracking.Tracker` with the same pose; its confirmed
  tracks pass through the float32 rows of ``obstacles/tracks``
  (:func:`koopman_nav.tracking.tracks_from_rows`), as koopman_mpc receives them;
- koopman_mpc: :class:`koopman_nav.pipeline.ControlStep` once per recorded command, with the
  inputs the node had: the odometry whose state, propagated over ``mpc.command_latency_s`` as
  the planner does, starts the ``koopman_mpc/plan`` it published with the command, the tracks
  up to the scan whose newest sample starts its predicted paths (``koopman_mpc/markers``); no
  plan after a command means the node commanded
  zero on stale inputs. Without those topics (``--align receipt``) the inputs are aligned by
  log time: the newest odometry logged before the command, the scans up to the newest
  ``obstacles/tracks`` stamp logged before it (else the scans logged before it), zero when
  older than ``stale_input_s``. The command is clipped to +-v_max.

Why the node's outputs align it: docs/recording.md, "Which inputs each step gets".

Without a recorded ``cmd_vel`` one step runs per scan (state: the odometry at the scan's stamp)
and only the replayed commands are reported. The goal is ``--goal``, else the one the recording's
``koopman_nav`` metadata holds, else the ``goal`` parameter of koopman_mpc; ``goal_pose``
messages in the file move it as they move the node's.

Exit status: 0 replayed; 1 ``--tolerance`` given and a command differs by more; 2 a bad
file (not an MCAP, no LiDAR or odometry topic) or bad arguments, with the reason on stderr.

:func:`record_scenario` writes such a file from the headless loop (simulator, the same core,
one command per period), which the tests replay.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
import json
import math
from pathlib import Path
import sys
from typing import Any

from koopman_nav import recording
from koopman_nav.evaluate import DEFAULT_PARAMETERS, load_configs, LoopConfigs
from koopman_nav.nodes.topics import PREDICTIONS_NAMESPACE
from koopman_nav.pipeline import PREDICTORS
from koopman_nav.replay_core import _mcap_io, record_scenario, ReplayCore, ReplayParameters
from koopman_nav.replay_result import format_result, ReplayResult, write_csv
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['format_result', 'main', 'record_scenario', 'replay', 'ReplayCore',
           'ReplayParameters', 'ReplayResult', 'write_csv']
EXIT_OK, EXIT_DIFFERS, EXIT_USAGE = 0, 1, 2
# [s] a tracks stamp and a scan stamp this close are the same scan (stamps are float seconds)
SAME_STAMP_S = 1e-6
ALIGNMENTS = ('auto', 'node', 'receipt')
# [m] a plan's first pose and its odometry's propagated position agree this closely
# (why 1 mm: docs/recording.md, "Matching tolerances")
PLAN_MATCH_M = 1e-3
# [m] a predicted path's first point is a track's newest sample, exactly (float32 rows)
TRACK_MATCH_M = 1e-6


def _odometry_table(path: Path, topic: str):
    from koopman_nav import ros_conversions as conv

    log_s, stamps, positions, velocities, orientations = [], [], [], [], []
    for item in _mcap_io().read_messages(path, [topic]):
        position, velocity, orientation, stamp_s = conv.odometry_to_arrays(item.message)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            continue
        log_s.append(item.log_time_s)
        stamps.append(stamp_s)
        positions.append(position)
        velocities.append(velocity)
        orientations.append(orientation)
    return (np.asarray(log_s), np.asarray(stamps), np.asarray(positions).reshape(-1, 3),
            np.asarray(velocities).reshape(-1, 3), np.asarray(orientations).reshape(-1, 4))


@dataclass
class _NodeInputs:
    """
    What koopman_mpc published with one recorded command.

    ``plan_start`` is the first pose of its plan (the measured position propagated over
    ``mpc.command_latency_s``) and ``plan_log_s`` when it was logged, ``tracks_stamp_s`` the
    stamp of the tracks message its predictions start from (None unknown); ``planned`` False
    when no plan followed the command (the node commanded zero on stale inputs).
    """

    planned: bool = True
    plan_start: NDArray[np.float64] | None = None
    plan_log_s: float = 0.0
    tracks_stamp_s: float | None = None


def _node_inputs(path: Path, topics: dict[str, str | None]) -> list[_NodeInputs]:
    """
    Return, per recorded command, what koopman_mpc published with it.

    The plan after the command (before the next), and the tracks message, logged by then,
    holding the newest sample a predicted path of its markers starts at.
    """
    from koopman_nav import ros_conversions as conv

    names = [topics[k] for k in ('cmd', 'plan', 'markers', 'tracks') if topics[k]]
    events: list[dict[str, Any]] = []
    tracks: list[tuple[float, float, NDArray[np.float64]]] = []  # (log, stamp, newest rows)
    for item in _mcap_io().read_messages(path, names):
        msg = item.message
        if item.topic == topics['cmd']:
            events.append({})
        elif item.topic == topics['tracks']:
            try:
                rows = conv.cloud_to_array(msg, conv.TRACK_FIELDS).astype(np.float64)
            except ValueError:
                continue
            newest = [rows[rows[:, 0] == i][np.argmin(rows[rows[:, 0] == i][:, 1]), 2:5]
                      for i in np.unique(rows[:, 0])]
            tracks.append((item.log_time_s, conv.stamp_to_seconds(msg.header.stamp),
                           np.asarray(newest).reshape(-1, 3)))
        elif not events:
            continue
        elif item.topic == topics['plan'] and 'plan' not in events[-1] and msg.poses:
            point = msg.poses[0].pose.position
            events[-1]['plan'] = (item.log_time_s, np.array([point.x, point.y, point.z]))
        elif item.topic == topics['markers'] and 'markers' not in events[-1]:
            firsts = [m.points[0] for m in msg.markers
                      if m.ns == PREDICTIONS_NAMESPACE and m.points]
            if firsts:
                events[-1]['markers'] = (item.log_time_s,
                                         np.array([firsts[0].x, firsts[0].y, firsts[0].z]))
    inputs = []
    for number, event in enumerate(events):
        if 'plan' not in event:  # the last command's plan may have come after the recording
            inputs.append(_NodeInputs(planned=number == len(events) - 1))
            continue
        found = _NodeInputs(plan_log_s=event['plan'][0], plan_start=event['plan'][1])
        if 'markers' in event:
            marker_log_s, point = event['markers']
            for log_s, stamp_s, newest in reversed(tracks):
                if log_s <= marker_log_s and newest.size and float(
                        np.abs(newest - point).max(axis=1).min()) <= TRACK_MATCH_M:
                    found.tracks_stamp_s = stamp_s
                    break
        inputs.append(found)
    return inputs


def _odometry_for_plan(core: ReplayCore, used: _NodeInputs, window_s: float,
                       odom_log: NDArray[np.float64], odom_p: NDArray[np.float64],
                       odom_v: NDArray[np.float64]) -> int:
    """
    Return the index of the odometry the node planned from.

    The one logged by the plan, within ``window_s`` before it, whose state propagated as the
    planner propagates it (its ``lead_state``, with the command in force) is the plan's first
    pose, within PLAN_MATCH_M; the newest of equals; -1 when none is.
    """
    count = int(np.searchsorted(odom_log, used.plan_log_s, side='right'))
    first = int(np.searchsorted(odom_log, used.plan_log_s - window_s, side='left'))
    planner = core.control_step.planner
    best, best_gap = -1, math.inf
    for index in range(count - 1, first - 1, -1):
        start = planner.lead_state(np.concatenate([odom_p[index], odom_v[index]]))[:3]
        gap = float(np.linalg.norm(start - used.plan_start))
        if gap < best_gap - 1e-12:
            best, best_gap = index, gap
    return best if best_gap <= PLAN_MATCH_M else -1


def replay(path: str | Path, configs: LoopConfigs | None = None,
           parameters: ReplayParameters | None = None, goal: ArrayLike | None = None,
           lidar_topic: str = recording.LIDAR_TOPIC, odom_topic: str = recording.ODOM_TOPIC,
           cmd_topic: str = recording.CMD_TOPIC, tracks_topic: str = recording.TRACKS_TOPIC,
           goal_topic: str = recording.GOAL_TOPIC, plan_topic: str = recording.PLAN_TOPIC,
           markers_topic: str = recording.MARKERS_TOPIC, align: str = 'auto') -> ReplayResult:
    """
    Replay the recording at ``path``; see the module docstring.

    ``align``: which inputs each control step gets. 'receipt': by log time, the newest
    odometry logged before the command and the scans of the tracks logged before it. 'node'
    (what 'auto', the default, means when ``koopman_mpc/plan`` was recorded): the inputs the
    node used, read off the plan and markers it published with the command (see
    :func:`_node_inputs`; what stays unknown is aligned by log time), and a command with no plan
    after it had stale inputs.

    Raises
    ------
    recording.RecordingError: not a ROS 2 MCAP, or no LiDAR or odometry topic in it.

    """
    from koopman_nav import ros_conversions as conv

    path = Path(path)
    configs = configs or load_configs()
    parameters = parameters or ReplayParameters()
    if align not in ALIGNMENTS:
        raise ValueError(f'align: expected one of {ALIGNMENTS}, got {align!r}')
    names = {'lidar': lidar_topic, 'odom': odom_topic, 'cmd': cmd_topic,
             'tracks': tracks_topic, 'goal': goal_topic, 'plan': plan_topic,
             'markers': markers_topic, 'detections': recording.DETECTIONS_TOPIC}
    resolved = recording.resolve_topics(path, names.values())
    topics = {key: resolved[name] for key, name in names.items()}
    for key in ('lidar', 'odom'):
        if topics[key] is None:
            raise recording.RecordingError(
                f'{path}: no {names[key]!r} topic (it holds '
                f'{sorted(recording.file_topics(path)) or "no topics"}); name it with '
                f'--{key}-topic')
    if goal is None:
        goal = recording.read_metadata(path).get('goal')
    if goal is None:
        goal = parameters.goal
    if goal is None:
        raise recording.RecordingError(f'{path}: no goal in the file; give --goal X Y Z')
    core = ReplayCore(configs, goal, parameters)
    odom_log, odom_stamp, odom_p, odom_v, odom_q = _odometry_table(path, topics['odom'])
    if odom_stamp.size == 0:
        raise recording.RecordingError(f'{path}: {topics["odom"]} holds no valid odometry')
    for stamp_s, position, orientation in zip(odom_stamp, odom_p, odom_q):
        core.add_odometry(stamp_s, position, orientation)

    wanted = [topics[k] for k in ('lidar', 'cmd', 'tracks', 'goal') if topics[k]]
    has_commands = topics['cmd'] is not None
    if align == 'auto':
        align = 'node' if topics['plan'] is not None and has_commands else 'receipt'
    if align == 'node' and topics['plan'] is None:
        raise recording.RecordingError(f'{path}: no {plan_topic!r} topic to align by')
    node_inputs = _node_inputs(path, topics) if align == 'node' else None
    # The scans perception_module processed: those it published detections for.
    detected = None
    if align == 'node' and topics['detections'] is not None:
        detected = {conv.stamp_to_seconds(item.message.header.stamp)
                    for item in _mcap_io().read_messages(path, [topics['detections']])}
    aligned = {'odometry_from_plan': 0, 'tracks_from_markers': 0}
    pending: list[tuple[float, float, Any]] = []  # (stamp_s, log_s, cloud) not yet processed
    tracks_ready_stamp = -math.inf  # newest recorded tracks stamp so far
    last_input_log_s: float | None = None  # log time of the newest processed scan
    recorded, replayed, active, times = [], [], [], []
    counts = {'scans': 0, 'commands': 0, 'odometry': int(odom_stamp.size), 'tracks': 0,
              'scans_not_detected_by_node': 0}
    start_s: float | None = None

    def process(until_stamp: float | None, until_log: float | None) -> None:
        nonlocal last_input_log_s
        keep = []
        for stamp_s, log_s, cloud in pending:
            due = ((until_stamp is not None and stamp_s <= until_stamp + SAME_STAMP_S)
                   or (until_log is not None and log_s <= until_log))
            if not due:
                keep.append((stamp_s, log_s, cloud))
                continue
            if detected is not None and stamp_s not in detected:
                counts['scans_not_detected_by_node'] += 1  # perception skipped it
                continue
            try:
                if cloud.header.frame_id != parameters.lidar_frame:
                    raise ValueError(f'frame {cloud.header.frame_id!r}')
                points = conv.cloud_to_points(cloud)
            except ValueError:  # perception rejects it too
                core.skipped_scans += 1
                continue
            if core.add_scan(stamp_s, points):
                last_input_log_s = log_s
        pending[:] = keep

    for item in _mcap_io().read_messages(path, wanted):
        if start_s is None:
            start_s = item.log_time_s
        msg = item.message
        if item.topic == topics['lidar']:
            counts['scans'] += 1
            pending.append((conv.stamp_to_seconds(msg.header.stamp), item.log_time_s, msg))
            if not has_commands:
                stamp_s = pending[-1][0]
                process(stamp_s, None)
                index = int(np.argmin(np.abs(odom_stamp - stamp_s)))
                command, _ = core.control(odom_p[index], odom_v[index])
                replayed.append(command)
                active.append(True)
                times.append(item.log_time_s - start_s)
        elif item.topic == topics['tracks']:
            counts['tracks'] += 1
            tracks_ready_stamp = max(tracks_ready_stamp, conv.stamp_to_seconds(msg.header.stamp))
        elif item.topic == topics['goal']:
            position = msg.pose.position
            new_goal = np.array([position.x, position.y, position.z])
            if np.all(np.isfinite(new_goal)):
                core.goal = new_goal
        elif item.topic == topics['cmd']:
            counts['commands'] += 1
            log_s = item.log_time_s
            used = node_inputs[counts['commands'] - 1] if node_inputs else _NodeInputs()
            if used.tracks_stamp_s is not None:
                process(used.tracks_stamp_s, None)
                aligned['tracks_from_markers'] += 1
            elif topics['tracks'] is not None:
                process(tracks_ready_stamp, None)
            else:
                process(None, log_s)
            index = int(np.searchsorted(odom_log, log_s, side='right')) - 1
            fresh = (index >= 0 and last_input_log_s is not None
                     and log_s - odom_log[index] <= parameters.stale_input_s
                     and log_s - last_input_log_s <= parameters.stale_input_s)
            if node_inputs is not None:
                fresh = used.planned and last_input_log_s is not None
                planned = (-1 if used.plan_start is None or not fresh else _odometry_for_plan(
                    core, used, parameters.stale_input_s + SAME_STAMP_S, odom_log, odom_p,
                    odom_v))
                if planned >= 0:
                    index = planned
                    aligned['odometry_from_plan'] += 1
            if fresh:
                command, _ = core.control(odom_p[index], odom_v[index])
            else:  # the node's zero command on stale inputs, which resets its planner
                command = np.zeros(3)
                core.control_step.planner.reset()
            recorded.append(conv.twist_to_velocity(msg) if all(
                math.isfinite(v) for v in (msg.linear.x, msg.linear.y, msg.linear.z))
                else np.full(3, np.nan))
            replayed.append(command)
            active.append(bool(fresh))
            times.append(log_s - start_s)
    counts['scans_processed'] = core.scans
    counts['scans_skipped'] = core.skipped_scans
    counts['detections'] = core.detections
    counts['refits'] = core.control_step.predictors.refits
    counts['fallbacks'] = core.fallbacks
    counts.update(aligned)
    return ReplayResult(
        path=path, topics=topics, times_s=np.asarray(times, dtype=np.float64),
        recorded=np.asarray(recorded, dtype=np.float64).reshape(-1, 3) if has_commands
        else None,
        replayed=np.asarray(replayed, dtype=np.float64).reshape(-1, 3),
        active=np.asarray(active, dtype=bool), counts=counts, goal=core.goal.copy(),
        complete=recording.is_complete(path))


# --- command line -------------------------------------------------------------------------------

def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = argparse.ArgumentParser(prog='python -m koopman_nav.replay',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('file', help='ROS 2 MCAP recording (.mcap)')
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS),
                        help='ROS 2 parameter file of the nodes (default: %(default)s)')
    parser.add_argument('--predictor', choices=PREDICTORS, default=None,
                        help='obstacle predictor (default: the parameter file)')
    parser.add_argument('--goal', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                        help="goal [m, map] (default: the recording's, else the parameter "
                             "file's)")
    parser.add_argument('--lidar-topic', default=recording.LIDAR_TOPIC)
    parser.add_argument('--odom-topic', default=recording.ODOM_TOPIC)
    parser.add_argument('--cmd-topic', default=recording.CMD_TOPIC)
    parser.add_argument('--tracks-topic', default=recording.TRACKS_TOPIC)
    parser.add_argument('--align', choices=ALIGNMENTS, default='auto',
                        help="inputs of each step: 'node' (read off koopman_mpc's plan and "
                             "markers), 'receipt' (by log time); 'auto': 'node' when the plan "
                             'was recorded')
    parser.add_argument('--json', metavar='FILE', help='also write the comparison as JSON')
    parser.add_argument('--csv', metavar='FILE',
                        help='also write one row per command: t_s, compared, recorded and '
                             'replayed x y z [m/s] (to plot where they part)')
    parser.add_argument('--tolerance', type=float, metavar='M_S', default=None,
                        help='exit 1 when a compared command differs by more than this [m/s]')
    args = parser.parse_args(argv)
    try:
        configs = load_configs(args.params, args.predictor)
        parameters = ReplayParameters.from_file(args.params)
    except (OSError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return EXIT_USAGE
    try:
        result = replay(args.file, configs, parameters, args.goal,
                        lidar_topic=args.lidar_topic, odom_topic=args.odom_topic,
                        cmd_topic=args.cmd_topic, tracks_topic=args.tracks_topic,
                        align=args.align)
    except recording.RecordingError as error:
        print(f'error: {error}', file=sys.stderr)
        return EXIT_USAGE
    for line in format_result(result):
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(result.summary()) + '\n', encoding='utf-8')
    if args.csv:
        write_csv(result, args.csv)
    data = result.comparison()
    if args.tolerance is not None and data.get('max_norm_m_s', 0.0) > args.tolerance:
        print(f"replayed commands differ by up to {data['max_norm_m_s']:.4f} m/s > "
              f'{args.tolerance} m/s', file=sys.stderr)
        return EXIT_DIFFERS
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
