"""
How a launch ended: the :class:`Outcome`, its summary lines and the progress line.

No ROS here; :mod:`koopman_nav.launch` fills an Outcome from the monitor's ``/sim/mission``
and ``/diagnostics``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any

from koopman_nav.sim import MissionStatus

EXIT_SUCCESS, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
# The timing series of /diagnostics (koopman_nav.nodes.common.CycleTimes.record): the node
# that measures the end-to-end latency and the names of the series.
LATENCY_NODE, LATENCY_SERIES, SHARE_SERIES, STAGE_PREFIX = ('koopman_mpc', 'latency', 'share',
                                                            'stage.')
CPU_SERIES = 'cpu'  # the cycles' CPU time (koopman_nav.nodes.common.CPU_SERIES)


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
