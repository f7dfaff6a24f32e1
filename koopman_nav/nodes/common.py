"""What every koopman_nav node shares: the Jazzy main(), read-only parameter declaration."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import fields
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor

from koopman_nav import ros_conversions as conv
from koopman_nav.nodes.qos import STATE_QOS
from koopman_nav.nodes import topics

WARN_PERIOD_S = 1.0  # [s] throttle of repeated warnings
DIAGNOSTICS_PERIOD_S = 1.0  # [s] wall time between two /diagnostics cycle reports
CYCLE_WINDOW = 500  # [-] newest cycle times a report summarises


def declare(node: Node, extra: Mapping[str, tuple[object, str]],
            groups: Sequence[tuple[str, object]] = (),
            runtime: Sequence[str] = ()) -> dict[str, object]:
    """Declare the node's parameters and return {name: value}.

    Every parameter is read-only except those named in ``runtime``, which ``ros2 param set``
    may change while the node runs (the node validates and applies them).

    Args
    ----
    extra: name -> (default, description) of the node's own parameters.
    groups: (prefix, defaults) pairs; every field of the dataclass instance ``defaults`` is
        declared as ``prefix.field`` with its value as the default (tuples as lists, as ROS
        parameters hold arrays).
    runtime: the names that stay settable at run time.
    """
    declared = [(name, default, text) for name, (default, text) in extra.items()]
    for prefix, defaults in groups:
        declared += [(f'{prefix}.{f.name}', getattr(defaults, f.name),
                      f'{type(defaults).__name__}.{f.name}') for f in fields(defaults)]
    unknown = set(runtime) - {name for name, _, _ in declared}
    if unknown:
        raise ValueError(f'runtime parameters {sorted(unknown)} are not declared')
    parameters = node.declare_parameters('', [
        (name, list(value) if isinstance(value, tuple) else value,
         ParameterDescriptor(description=text + (' (settable at run time)' if name in runtime
                                                 else ''), read_only=name not in runtime))
        for name, value, text in declared])
    return {parameter.name: parameter.value for parameter in parameters}


def run(make_node: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run one node until shutdown, the Jazzy way (rclpy.init returns None there)."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A message taken while a signal shuts the context down fails in rclpy's C layer;
        # at shutdown that is no error (any other time it is, and is raised).
        if rclpy.ok():
            raise
    finally:
        # A second Ctrl-C (a terminal and ros2 launch both send one) must not cut the cleanup
        # short with a traceback; the cleanup is bounded.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


class CycleTimes:
    """Measures a node's work per cycle and reports it on /diagnostics once a second.

    ``with cycle_times.measure(): ...`` around the work of one callback (conversion in, core,
    conversion out); the report holds count, p50, p99 and max [ms] of the newest
    :data:`CYCLE_WINDOW` cycles. The timer runs on the steady clock, so reports also flow in
    simulated time.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._durations_s: deque[float] = deque(maxlen=CYCLE_WINDOW)
        self._count = 0
        self._publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, STATE_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(DIAGNOSTICS_PERIOD_S, self._report, clock=self._steady)

    @contextmanager
    def measure(self) -> Iterator[None]:
        """Time the enclosed block as one cycle (also when it raises)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self._durations_s.append(time.perf_counter() - start)
            self._count += 1

    @property
    def durations_s(self) -> list[float]:
        """The newest cycle times [s], oldest first."""
        return list(self._durations_s)

    def _report(self) -> None:
        self._publisher.publish(conv.cycle_diagnostics(
            self._node.get_name(), self._durations_s,
            self._node.get_clock().now().nanoseconds * 1e-9, count=self._count))
