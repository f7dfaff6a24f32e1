"""Cycle times and timing series <-> diagnostic_msgs/DiagnosticArray (/diagnostics)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from koopman_nav.ros_conversions.stamps import seconds_to_stamp
import numpy as np

CYCLE_KEYS = ('count', 'p50_ms', 'p99_ms', 'max_ms')
CYCLE_SUFFIX = ': cycle'  # a DiagnosticStatus name '<node>: cycle' carries its cycle times
MS_PER_S = 1e3


SERIES_KEYS = ('count', 'p50_ms', 'p95_ms', 'p99_ms', 'max_ms')
SERIES_PERCENTILES = (50.0, 95.0, 99.0)


def cycle_diagnostics(node_name: str, durations_s: Sequence[float], stamp_s: float,
                      count: int | None = None,
                      percentiles: Sequence[float] = (50.0, 99.0),
                      series: Mapping[str, tuple[Sequence[float], int]] | None = None
                      ) -> DiagnosticArray:
    """
    Return a /diagnostics message with one node's cycle times (count, p50, p99, max [ms]).

    The standard ROS diagnostics topic: any tool (rqt_runtime_monitor, the launcher) reads it.
    ``count`` is the number of cycles since the start (default: len(durations_s)); the
    percentiles are those of ``durations_s`` [s].

    ``series``: name -> (newest durations [s], count since the start) of the node's other
    timings (the stages of its cycle, its share of the end-to-end latency, the latency
    itself); each becomes one more status ``'<node>: <name>'`` with the keys
    :data:`SERIES_KEYS` (:func:`series_from_diagnostics` reads them).
    """
    msg = _cycle_diagnostics(node_name, durations_s, stamp_s, count, percentiles)
    for name, (values_s, total) in (series or {}).items():
        if name == CYCLE_SUFFIX[2:]:
            raise ValueError(f'series: {name!r} is the cycle status itself')
        msg.status.append(_series_status(node_name, name, values_s, total))
    return msg


def _series_status(node_name: str, name: str, values_s: Sequence[float], total: int
                   ) -> DiagnosticStatus:
    values = np.asarray(values_s, dtype=np.float64) * MS_PER_S
    if values.size:
        figures = [int(total), *np.percentile(values, SERIES_PERCENTILES), values.max()]
    else:
        figures = [int(total), math.nan, math.nan, math.nan, math.nan]
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=f'{node_name}: {name}',
                              message='timing', hardware_id=node_name)
    status.values = [KeyValue(key=key, value=f'{value:g}' if key != 'count' else str(value))
                     for key, value in zip(SERIES_KEYS, figures)]
    return status


def series_from_diagnostics(msg: DiagnosticArray, nodes: Sequence[str] | None = None
                            ) -> dict[str, dict[str, dict[str, float]]]:
    """
    Return {node: {series: {count, p50_ms, p95_ms, p99_ms, max_ms}}} of a /diagnostics message.

    The timing statuses (:func:`cycle_diagnostics`' ``series``); the cycle statuses, other
    statuses and unreadable values are skipped.
    """
    result: dict[str, dict[str, dict[str, float]]] = {}
    for status in msg.status:
        if status.message != 'timing' or ': ' not in status.name:
            continue
        node, name = status.name.split(': ', 1)
        if nodes is not None and node not in nodes:
            continue
        values = _numeric_values(status)
        if set(SERIES_KEYS) <= set(values):
            result.setdefault(node, {})[name] = values
    return result


def _numeric_values(status: DiagnosticStatus) -> dict[str, float]:
    """Return a status's key-values that parse as numbers (the others are skipped)."""
    values = {}
    for item in status.values:
        try:
            values[item.key] = float(item.value)
        except ValueError:
            continue
    return values


def _cycle_diagnostics(node_name: str, durations_s: Sequence[float], stamp_s: float,
                       count: int | None, percentiles: Sequence[float]) -> DiagnosticArray:
    values = np.asarray(durations_s, dtype=np.float64) * MS_PER_S
    total = values.size if count is None else int(count)
    if values.size:
        p50, p99 = np.percentile(values, percentiles)
        figures = [total, p50, p99, values.max()]
    else:
        figures = [total, math.nan, math.nan, math.nan]
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=node_name + CYCLE_SUFFIX,
                              message='cycle time', hardware_id=node_name)
    status.values = [KeyValue(key=key, value=f'{value:g}' if key != 'count' else str(value))
                     for key, value in zip(CYCLE_KEYS, figures)]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = seconds_to_stamp(stamp_s)
    return msg


def cycle_times_from_diagnostics(msg: DiagnosticArray) -> dict[str, dict[str, float]]:
    """
    Return {node: {count, p50_ms, p99_ms, max_ms}} of the cycle statuses in a /diagnostics.

    Other statuses and unreadable values are skipped.
    """
    result = {}
    for status in msg.status:
        if not status.name.endswith(CYCLE_SUFFIX):
            continue
        values = _numeric_values(status)
        if set(CYCLE_KEYS) <= set(values):
            result[status.name[:-len(CYCLE_SUFFIX)]] = values
    return result
