"""
What every koopman_nav node shares.

The Jazzy main() (:func:`run`), read-only parameter declaration (:func:`declare`), cycle times on
/diagnostics (:class:`CycleTimes`), the odometry looked up by stamp (:class:`PoseBuffer`) and
the wall time of a stamp (:class:`StampWallClock`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import fields
import functools
import math
import signal
import time
from typing import Generic, TypeVar

from diagnostic_msgs.msg import DiagnosticArray
from koopman_nav import ros_conversions as conv
from koopman_nav.nodes import topics
from koopman_nav.nodes.qos import CLOCK_KEPT_QOS, POSE_BUFFER, STATE_QOS
from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

WARN_PERIOD_S = 1.0  # [s] throttle of repeated warnings
DIAGNOSTICS_PERIOD_S = 1.0  # [s] wall time between two /diagnostics cycle reports
CYCLE_WINDOW = 500  # [-] newest cycle times a report summarises
CPU_SERIES = 'cpu'  # the series of the cycles' CPU time (the calling thread's)
PoseT = TypeVar('PoseT')


def declare(node: Node, extra: Mapping[str, tuple[object, str]],
            groups: Sequence[tuple[str, object]] = (),
            runtime: Sequence[str] = ()) -> dict[str, object]:
    """
    Declare the node's parameters and return {name: value}.

    Every parameter is read-only except those named in ``runtime``, which ``ros2 param set``
    may change while the node runs (the node validates and applies them).

    Parameters
    ----------
    node
        The node that declares them.
    extra
        Name -> (default, description) of the node's own parameters.
    groups
        (prefix, defaults) pairs; every field of the dataclass instance ``defaults`` is
        declared as ``prefix.field`` with its value as the default (tuples as lists, as ROS
        parameters hold arrays).
    runtime
        The names that stay settable at run time.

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


def guarded(node: Node, callback: Callable[..., None]) -> Callable[..., None]:
    """
    Wrap a subscription or timer callback so that an exception in it cannot end the node.

    The exception is logged as an error, at most once per WARN_PERIOD_S per callback (with how
    many went unlogged), and the message is dropped. While the node's context shuts down it is
    raised as before (:func:`run` then ends the node quietly). The wrapper keeps the callback's
    signature, from which rclpy decides whether to pass the message info too.
    """
    name = getattr(callback, '__name__', 'callback').lstrip('_')
    state = {'next_s': -math.inf, 'unlogged': 0}

    @functools.wraps(callback)
    def wrapper(*args):
        try:
            return callback(*args)
        except Exception as error:  # noqa: BLE001 - one bad message must not end the node
            if not node.context.ok():
                raise
            now_s = time.monotonic()
            if now_s < state['next_s']:
                state['unlogged'] += 1
                return None
            unlogged, state['unlogged'] = state['unlogged'], 0
            state['next_s'] = now_s + WARN_PERIOD_S
            node.get_logger().error(
                f'{name} failed and was skipped: {error!r}'
                + (f' ({unlogged} more failures since the last report)' if unlogged else ''))
            return None

    return wrapper


def run(make_node: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run one node until shutdown, the Jazzy way (rclpy.init returns None there)."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        # Also the process's first log call, which sets up rclpy's logging backend (tens of
        # ms): here, before spinning, rather than in a node's first cycle.
        node.get_logger().info('ready')
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - judged by whether a shutdown is under way
        # A message taken or published while a signal shuts the context down fails in
        # rclpy's C layer (RuntimeError, InvalidHandle, ...); at shutdown that is no error (any
        # other time it is, and is raised).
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
    """
    Measures a node's work per cycle and reports it on /diagnostics once a second.

    ``with cycle_times.measure(): ...`` around the work of one callback (conversion in, core,
    conversion out); the report holds count, p50, p99 and max [ms] of the newest
    :data:`CYCLE_WINDOW` cycles. The timer runs on the steady clock, so reports also flow in
    simulated time.

    ``record(name, seconds)`` adds one value to a named series (a stage of the cycle,
    ``'stage.<stage>'``; the node's share of the end-to-end latency, ``'share'``; the latency
    itself, ``'latency'``; the cycles' CPU time, ``'cpu'``), reported as one more status
    ``'<node>: <name>'`` with count, p50, p95, p99 and max
    (:func:`koopman_nav.ros_conversions.series_from_diagnostics`).
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._durations_s: deque[float] = deque(maxlen=CYCLE_WINDOW)
        self._count = 0
        self._series: dict[str, deque[float]] = {}
        self._series_counts: dict[str, int] = {}
        self._publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, STATE_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(DIAGNOSTICS_PERIOD_S, guarded(node, self._report),
                          clock=self._steady)

    @contextmanager
    def measure(self) -> Iterator[None]:
        """Time the enclosed block as one cycle (also when it raises)."""
        start, cpu = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            self.add_cycle(time.perf_counter() - start, time.thread_time() - cpu)

    def add_cycle(self, seconds: float, cpu_seconds: float | None = None) -> None:
        """
        Count one cycle timed by the caller (a callback that is a cycle only sometimes).

        ``cpu_seconds``, the thread's CPU time in it, goes to the series ``'cpu'`` (on a busy
        machine the wall time holds the waits for a core, the CPU time does not).
        """
        self._durations_s.append(float(seconds))
        self._count += 1
        if cpu_seconds is not None:
            self.record(CPU_SERIES, cpu_seconds)

    def record(self, name: str, seconds: float) -> None:
        """Add ``seconds`` to the series ``name``."""
        values = self._series.get(name)
        if values is None:
            values = self._series[name] = deque(maxlen=CYCLE_WINDOW)
            self._series_counts[name] = 0
        values.append(float(seconds))
        self._series_counts[name] += 1

    @property
    def durations_s(self) -> list[float]:
        """Return the newest cycle times [s], oldest first."""
        return list(self._durations_s)

    def series_s(self, name: str) -> list[float]:
        """Return the newest values [s] of the series ``name``, oldest first ([] if none)."""
        return list(self._series.get(name, ()))

    def _report(self) -> None:
        self._publisher.publish(conv.cycle_diagnostics(
            self._node.get_name(), self._durations_s,
            self._node.get_clock().now().nanoseconds * 1e-9, count=self._count,
            series={name: (values, self._series_counts[name])
                    for name, values in self._series.items()}))


class PoseBuffer(Generic[PoseT]):
    """
    The poses a node received last, looked up by stamp.

    perception_module and obstacle_tracker keep the sensor pose of each odometry message here
    and look up the one of a cloud's instant. It keeps the ``capacity`` poses added last, in
    whatever order their stamps come; :meth:`at` is the pose whose stamp is nearest, within
    ``max_age_s``. Why 200 poses: docs/design/nodes.md, "The pose buffer".
    """

    def __init__(self, max_age_s: float, capacity: int = POSE_BUFFER) -> None:
        self.max_age_s = float(max_age_s)
        self._entries: deque[tuple[float, PoseT]] = deque(maxlen=capacity)

    def append(self, entry: tuple[float, PoseT]) -> None:
        """Add one (stamp [s], pose); when full, the pose added first goes."""
        stamp_s, pose = entry
        self._entries.append((float(stamp_s), pose))

    def at(self, stamp_s: float) -> PoseT | None:
        """Return the pose whose stamp is nearest ``stamp_s`` (first added on a tie), or None."""
        if not self._entries:
            return None
        stamp, pose = min(self._entries, key=lambda item: abs(item[0] - stamp_s))
        return pose if abs(stamp - stamp_s) <= self.max_age_s else None

    @property
    def last_stamp_s(self) -> float | None:
        """Stamp [s] of the pose added last (None when empty)."""
        return self._entries[-1][0] if self._entries else None

    def __len__(self) -> int:
        return len(self._entries)


def wall_ns() -> int:
    """Return the system clock [ns], the clock of every process's DDS source timestamps."""
    return time.time_ns()


def source_ns(info: Mapping[str, int] | None) -> int | None:
    """
    Return the DDS source timestamp [ns, system clock] of a message (None when unknown).

    ``info`` is the message info rclpy hands a two-argument subscription callback.
    """
    if not info:
        return None
    stamp = info.get('source_timestamp')
    return int(stamp) if stamp else None


class StampWallClock:
    """
    When, on the system clock, a node's ROS time was a given stamp.

    It is the origin of the end-to-end latency "now - scan stamp" in wall time.
    Without use_sim_time ROS time is the system clock, and a stamp is its own wall time. Under
    use_sim_time (the lockstep simulator), the wall time of stamp S is the source timestamp of
    the /clock message that set the time to S: the simulator publishes it right after the scan
    stamped S (koopman_nav.nodes.simulator_node); a stamp between two /clock instants (the
    middle scan of a period when the LiDAR is faster than the control rate) has none, and its
    latency is not measured. :meth:`wall_ns_of` may not know it yet when
    asked (the /clock callback can run after the one that needs it): :meth:`when_known`
    defers the question.
    """

    KEPT = 256  # [-] /clock instants remembered (51 s at 5 Hz)

    def __init__(self, node: Node) -> None:
        self.sim_time = bool(node.get_parameter('use_sim_time').value)
        self._walls: dict[int, int] = {}
        self._order: deque[int] = deque()
        self._pending: list[tuple[int, Callable[[int], None]]] = []
        if self.sim_time:
            node.create_subscription(ClockMsg, topics.CLOCK, guarded(node, self._on_clock),
                                     CLOCK_KEPT_QOS)

    def _on_clock(self, msg, info) -> None:  # two arguments: rclpy passes the message info
        stamp_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        wall = source_ns(info) or wall_ns()
        if stamp_ns in self._walls:
            return
        self._walls[stamp_ns] = wall
        self._order.append(stamp_ns)
        while len(self._order) > self.KEPT:
            self._walls.pop(self._order.popleft(), None)
        if self._pending:
            waiting, self._pending = self._pending, []
            for stamp, callback in waiting:
                self.when_known(stamp, callback)

    def wall_ns_of(self, stamp_ns: int) -> int | None:
        """Return the wall time [ns] of the ROS time ``stamp_ns``, or None if not known yet."""
        if not self.sim_time:
            return int(stamp_ns)
        return self._walls.get(int(stamp_ns))

    def when_known(self, stamp_ns: int, callback: Callable[[int], None]) -> None:
        """
        Call ``callback(wall_ns)`` once the wall time of ``stamp_ns`` is known.

        At once if it is; the request is forgotten after KEPT newer instants.
        """
        wall = self.wall_ns_of(stamp_ns)
        if wall is not None:
            callback(wall)
        elif self._order and stamp_ns < self._order[0]:
            return  # older than anything remembered: never known
        else:
            self._pending = [item for item in self._pending
                             if not self._order or item[0] >= self._order[0]]
            self._pending.append((int(stamp_ns), callback))
