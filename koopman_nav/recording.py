"""
ROS 2 MCAP recording and reading: the files ``ros2 bag``, Foxglove and PlotJuggler open.

A file written here follows rosbag2's MCAP storage profile:

- the MCAP header's profile is ``ros2``;
- every channel's message encoding is ``cdr`` (the bytes a ROS 2 subscription takes, as
  ``rclpy.serialization.serialize_message`` makes them);
- every schema is named as ROS 2 names the type (``sensor_msgs/msg/PointCloud2``), its encoding
  is ``ros2msg`` and its text the full message definition: the type's ``.msg`` file, then each
  type it uses, depth first, after a line of 80 ``=`` and a ``MSG: package/Type`` line (the
  text rosbag2 writes, read from the ``.msg`` files the message packages install in
  ``share/<package>/msg``);
- channels carry ``offered_qos_profiles`` only when the caller gives them (rosbag2 then uses
  its defaults on play);
- the log time of a message is the receipt time [ns, system clock], as ``ros2 bag record``
  stamps it; publish time is the same.

:class:`McapRecorder` writes (topic, CDR bytes, log time); :func:`cdr_messages` reads a file
back as (topic, type name, log time, CDR bytes). No rclpy here: serialising and deserialising
messages, the live recording from a graph (raw subscriptions) and the mission rows of a
recorded mission are in :mod:`koopman_nav.nodes.mcap_io`.

Topic names are the constants below, taken from :mod:`koopman_nav.nodes.topics` (relative, so a
namespace moves them; ``/clock``, ``/tf`` and ``/tf_static`` global); a recorded topic matches
a name when it is that name with or without a leading '/', or that name under a namespace
(``/uav1/cmd_vel`` matches ``cmd_vel``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
import importlib
import json
import os
from pathlib import Path
import re
import sys
import time
from typing import Any

from koopman_nav.nodes import topics

# --- the graph's topics (relative names, from the nodes' one home of them) -----------------------
LIDAR_TOPIC = topics.LIDAR_POINTS
ODOM_TOPIC = topics.UAV_ODOM
CMD_TOPIC = topics.CMD_VEL
DETECTIONS_TOPIC = topics.DETECTIONS
TRACKS_TOPIC = topics.TRACKS
TRUTH_TOPIC = topics.SIM_OBSTACLES
MISSION_TOPIC = topics.SIM_MISSION
MARKERS_TOPIC = topics.PLAN_MARKERS
DIAGNOSTICS_TOPIC = topics.DIAGNOSTICS
PLAN_TOPIC = topics.PLAN
TRACK_MARKERS_TOPIC = topics.TRACK_MARKERS
GOAL_TOPIC = topics.GOAL_POSE
BRIDGE_STATE_TOPIC = topics.BRIDGE_STATE
BRIDGE_FAILURE_TOPIC = topics.BRIDGE_FAILURE
CLOCK_TOPIC = topics.CLOCK  # global by ROS convention, as /tf and /tf_static
TF_TOPIC = '/tf'
TF_STATIC_TOPIC = '/tf_static'

# topic: ROS 2 type of every topic the launcher records
GRAPH_TOPICS = {
    LIDAR_TOPIC: 'sensor_msgs/msg/PointCloud2',
    ODOM_TOPIC: 'nav_msgs/msg/Odometry',
    CMD_TOPIC: 'geometry_msgs/msg/Twist',
    DETECTIONS_TOPIC: 'sensor_msgs/msg/PointCloud2',
    TRACKS_TOPIC: 'sensor_msgs/msg/PointCloud2',
    TRUTH_TOPIC: 'sensor_msgs/msg/PointCloud2',
    MISSION_TOPIC: 'std_msgs/msg/String',
    MARKERS_TOPIC: 'visualization_msgs/msg/MarkerArray',
    DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    PLAN_TOPIC: 'nav_msgs/msg/Path',
    TRACK_MARKERS_TOPIC: 'visualization_msgs/msg/MarkerArray',
    GOAL_TOPIC: 'geometry_msgs/msg/PoseStamped',
    BRIDGE_STATE_TOPIC: 'std_msgs/msg/String',
    BRIDGE_FAILURE_TOPIC: 'std_msgs/msg/String',
    CLOCK_TOPIC: 'rosgraph_msgs/msg/Clock',  # lockstep: the sim time, played back with the rest
    TF_TOPIC: 'tf2_msgs/msg/TFMessage',  # these two only where tf2_msgs is installed
    TF_STATIC_TOPIC: 'tf2_msgs/msg/TFMessage',
}
# Topics published latched (transient local): recorded with a transient-local subscription.
LATCHED_TOPICS = frozenset(name.lstrip('/') for name in (
    MISSION_TOPIC, BRIDGE_STATE_TOPIC, BRIDGE_FAILURE_TOPIC, TF_STATIC_TOPIC))
# Topics published best effort (sensor data): recorded with a best-effort subscription.
BEST_EFFORT_TOPICS = frozenset({LIDAR_TOPIC.lstrip('/')})
RECORD_DEPTH = 100  # [-] queue depth of the recording subscriptions (bursts in lockstep)

PROFILE = 'ros2'
MESSAGE_ENCODING = 'cdr'
SCHEMA_ENCODING = 'ros2msg'
DEFINITION_SEPARATOR = '=' * 80
METADATA_NAME = 'koopman_nav'  # MCAP metadata record: the mission (goal, scenario, parameters)
PREDICTIONS_NAMESPACE = 'predictions'  # = ros_conversions.PREDICTIONS_NAMESPACE (no messages here)
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})
_FIELD_TYPE = re.compile(r'^([A-Za-z0-9_/]+)')  # a field's base type (no array, no bound)


class RecordingError(ValueError):
    """A file that is not a readable ROS 2 MCAP, or misses what was asked of it."""


# --- message definitions -------------------------------------------------------------------------

def _share_prefixes(package: str) -> list[Path]:
    """
    Return the prefixes ``share/<package>`` may lie under.

    AMENT_PREFIX_PATH, the prefix the package's Python module is installed under
    (``<prefix>/lib/pythonX.Y/site-packages/<package>``), this interpreter's prefix.
    """
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    try:
        from ament_index_python.packages import get_package_prefix
        prefixes.insert(0, Path(get_package_prefix(package)))
    except Exception:  # noqa: BLE001 (no ament index: fall back to the paths below)
        pass
    try:
        module = importlib.import_module(package)
        prefixes.append(Path(module.__file__).resolve().parents[4])
    except (ImportError, AttributeError, TypeError, IndexError):
        pass
    prefixes += [Path(sys.prefix), Path(sys.base_prefix)]
    return list(dict.fromkeys(prefixes))


def _msg_file(type_name: str) -> Path:
    """Return the installed ``.msg`` file of ``package/msg/Type`` (or ``package/Type``)."""
    package, name = _split_type(type_name)
    for prefix in _share_prefixes(package):
        path = prefix / 'share' / package / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    raise RecordingError(f'{type_name}: no {package}/msg/{name}.msg installed (looked in '
                         f'share/{package}/msg under AMENT_PREFIX_PATH and {sys.prefix})')


def _split_type(type_name: str) -> tuple[str, str]:
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise RecordingError(f'{type_name!r}: expected a message type package/msg/Type')


def _dependencies(package: str, text: str) -> list[str]:
    """Return the non-primitive field types of a ``.msg`` text, as ``package/Type``."""
    found = []
    for line in text.splitlines():
        words = line.split('#', 1)[0].split()
        if len(words) < 2:
            continue
        match = _FIELD_TYPE.match(words[0])
        base = match.group(1) if match else ''
        if not base or base in PRIMITIVE_TYPES:
            continue  # constants are primitives too
        if '/' in base:
            dep_package, dep_name = _split_type(base)
        elif base == 'Header':
            dep_package, dep_name = 'std_msgs', 'Header'
        else:
            dep_package, dep_name = package, base
        found.append(f'{dep_package}/{dep_name}')
    return list(dict.fromkeys(found))


def message_definition(type_name: str) -> str:
    """
    Return the full ``ros2msg`` definition of ``type_name`` as rosbag2 writes it.

    The type's ``.msg`` text, then each type it depends on (depth first, each once) after the
    separator and a ``MSG: package/Type`` line.
    """
    package, _ = _split_type(type_name)
    text = _msg_file(type_name).read_text(encoding='utf-8')
    parts = [text.rstrip('\n')]
    seen = {'/'.join(_split_type(type_name))}
    stack = list(reversed(_dependencies(package, text)))
    while stack:
        dependency = stack.pop()
        if dependency in seen:
            continue
        seen.add(dependency)
        dep_package, _ = _split_type(dependency)
        dep_text = _msg_file(dependency).read_text(encoding='utf-8')
        parts.append(f'{DEFINITION_SEPARATOR}\nMSG: {dependency}\n{dep_text.rstrip()}')
        stack.extend(reversed([d for d in _dependencies(dep_package, dep_text)
                               if d not in seen]))
    return '\n'.join(parts) + '\n'


def type_name_of(message: Any) -> str:
    """Return ``package/msg/Type`` of an rclpy message instance or class."""
    cls = message if isinstance(message, type) else type(message)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'


def message_class(type_name: str) -> type:
    """Return the rclpy message class of ``package/msg/Type``."""
    package, name = _split_type(type_name)
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError) as error:
        raise RecordingError(f'{type_name}: message type not importable ({error})') from error


# --- writing -------------------------------------------------------------------------------------

def absolute_topic(topic: str) -> str:
    """Return ``topic`` with one leading '/' (as rosbag2 stores the resolved names)."""
    return '/' + topic.lstrip('/')


class McapRecorder:
    """
    An MCAP file in rosbag2's profile, written one message at a time.

    ``write(topic, message, log_time_ns)`` takes CDR bytes (then ``type_name`` is required) or,
    given a ``serialize`` function (as :class:`koopman_nav.nodes.mcap_io.McapRecorder` passes
    rclpy's), a message object; the schema and channel of a topic are written before its first
    message. ``close()`` (or the context manager) writes the summary; a file that was
    not closed has no summary, and MCAP readers still recover its chunks.
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Any] | None = None,
                 qos_profiles: Mapping[str, str] | None = None,
                 serialize: Callable[[Any], bytes] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        self._serialize = serialize
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open('wb')
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library='koopman_nav')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[str, int] = {}
        self._qos = dict(qos_profiles or {})
        self.counts: dict[str, int] = {}
        self._closed = False
        if metadata:
            self._writer.add_metadata(METADATA_NAME, {str(k): json.dumps(v)
                                                      for k, v in metadata.items()})

    def _channel(self, topic: str, type_name: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != type_name:
                raise RecordingError(f'{topic}: recorded as {known[1]}, now given {type_name}')
            return known[0]
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING,
                data=message_definition(type_name).encode('utf-8'))
            self._schemas[type_name] = schema_id
        metadata = {}
        if topic in self._qos:
            metadata['offered_qos_profiles'] = self._qos[topic]
        channel_id = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                   schema_id=schema_id, metadata=metadata)
        self._channels[topic] = (channel_id, type_name)
        return channel_id

    def write(self, topic: str, message: Any, log_time_ns: int | None = None,
              type_name: str | None = None) -> None:
        """
        Write one message (an rclpy message, or CDR bytes with ``type_name``).

        On ``topic`` (made absolute) at ``log_time_ns`` [ns] (default: now, system clock).
        """
        if self._closed:
            return
        if isinstance(message, (bytes, bytearray, memoryview)):
            if type_name is None:
                raise ValueError(f'{topic}: serialised bytes need their type_name')
            data = bytes(message)
        elif self._serialize is None:
            raise TypeError(f'{topic}: this recorder takes CDR bytes; to write message objects '
                            f'use koopman_nav.nodes.mcap_io.McapRecorder (rclpy serialises)')
        else:
            type_name = type_name or type_name_of(message)
            data = self._serialize(message)
        topic = absolute_topic(topic)
        package, name = _split_type(type_name)
        channel_id = self._channel(topic, f'{package}/msg/{name}')
        stamp = time.time_ns() if log_time_ns is None else int(log_time_ns)
        sequence = self._sequence.get(topic, 0)
        self._sequence[topic] = sequence + 1
        self._writer.add_message(channel_id=channel_id, log_time=stamp, data=data,
                                 publish_time=stamp, sequence=sequence)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Write the summary and close the file (again: nothing)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> 'McapRecorder':
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()


# --- reading -------------------------------------------------------------------------------------

def topic_matches(recorded: str, wanted: str) -> bool:
    """
    Say whether the stored topic ``recorded`` is the topic ``wanted``.

    It is when it is ``wanted`` with or without a leading '/', or ``wanted`` (relative) under
    a namespace.
    """
    recorded, bare = recorded.lstrip('/'), wanted.lstrip('/')
    if wanted.startswith('/'):
        return recorded == bare
    return recorded == bare or recorded.endswith('/' + bare)


def _open_reader(path: str | Path):
    from mcap.reader import make_reader

    path = Path(path)
    try:
        handle = path.open('rb')
    except OSError as error:
        raise RecordingError(f'{path}: cannot open ({error.strerror or error})') from error
    try:
        reader = make_reader(handle)
        header = reader.get_header()
    except Exception as error:  # noqa: BLE001 (mcap raises several kinds on a bad file)
        handle.close()
        raise RecordingError(f'{path}: not an MCAP file ({error})') from error
    return handle, reader, header


def _summary(reader: Any) -> Any:
    """
    Return the file's summary, or None when it has none or it is unreadable.

    A recording that was not closed (killed, or the disk filled) has none.
    """
    try:
        return reader.get_summary()
    except Exception:  # noqa: BLE001 (garbage where the footer should be)
        return None


def is_complete(path: str | Path) -> bool:
    """
    Say whether the file has its summary (it was closed).

    A file without one is read record by record up to its last complete chunk.
    """
    handle, reader, _ = _open_reader(path)
    with handle:
        return _summary(reader) is not None


def _iter_records(path: str | Path) -> Iterator[tuple[Any, Any, Any]]:
    """
    Yield (schema, channel, message) of every message.

    In log-time order through the summary's index, or, without a summary, in file order up
    to the first incomplete record.
    """
    from mcap.reader import NonSeekingReader

    handle, reader, header = _open_reader(path)
    with handle:
        if header.profile and header.profile != PROFILE:
            raise RecordingError(f'{path}: MCAP profile {header.profile!r}, expected '
                                 f'{PROFILE!r} (a ROS 2 recording)')
        if _summary(reader) is not None:
            try:
                yield from reader.iter_messages(log_time_order=True)
            except Exception as error:  # noqa: BLE001 (corrupt chunks)
                raise RecordingError(f'{path}: unreadable MCAP data ({error})') from error
            return
        handle.seek(0)
        try:
            yield from NonSeekingReader(handle).iter_messages(log_time_order=False)
        except Exception:  # noqa: BLE001 (the truncated end of a recording that was cut off)
            return


def file_topics(path: str | Path) -> dict[str, str]:
    """Return {topic: type name} of every channel in the file."""
    handle, reader, _ = _open_reader(path)
    with handle:
        summary = _summary(reader)
        if summary is not None:
            return {c.topic: summary.schemas[c.schema_id].name
                    for c in summary.channels.values() if c.schema_id in summary.schemas}
    topics = {}
    for schema, channel, _ in _iter_records(path):
        topics.setdefault(channel.topic, schema.name if schema else '')
    return topics


def resolve_topics(path: str | Path, wanted: Iterable[str]) -> dict[str, str | None]:
    """Return {wanted name: the file's topic it matches, or None}; RecordingError if ambiguous."""
    stored = file_topics(path)
    result: dict[str, str | None] = {}
    for name in wanted:
        hits = [topic for topic in stored if topic_matches(topic, name)]
        exact = [topic for topic in hits if topic.lstrip('/') == name.lstrip('/')]
        if len(exact) == 1:
            hits = exact
        if len(hits) > 1:
            raise RecordingError(f'{path}: {name!r} matches several topics {sorted(hits)}; '
                                 'give the full name')
        result[name] = hits[0] if hits else None
    return result


def read_metadata(path: str | Path) -> dict[str, Any]:
    """Return the ``koopman_nav`` metadata record (goal, scenario, ...), {} when absent."""
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    handle, reader, _ = _open_reader(path)
    with handle:
        records: Iterable[Any]
        if _summary(reader) is not None:
            records = reader.iter_metadata()
        else:  # no index: the records as they come, up to the cut
            handle.seek(0)
            records = StreamReader(handle).records
        try:
            for record in records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return {k: json.loads(v) for k, v in record.metadata.items()}
        except Exception:  # noqa: BLE001 (a truncated end, or unparsable values)
            return {}
    return {}


def cdr_messages(path: str | Path, topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
    """
    Yield (topic, type name, log time [ns], CDR bytes) of the messages of ``topics``.

    Names as :func:`topic_matches` takes them (None: all); in log-time order (file order in a
    file without summary, see :func:`is_complete`).
    :func:`koopman_nav.nodes.mcap_io.read_messages` deserialises them.
    """
    wanted = None if topics is None else list(topics)
    for schema, channel, message in _iter_records(path):
        if wanted is not None and not any(topic_matches(channel.topic, name)
                                          for name in wanted):
            continue
        if channel.message_encoding != MESSAGE_ENCODING or schema is None:
            raise RecordingError(f'{path}: {channel.topic} is encoded '
                                 f'{channel.message_encoding!r}, expected cdr')
        yield channel.topic, schema.name, message.log_time, message.data


def summarise(path: str | Path) -> dict[str, Any]:
    """Return {'topics': {topic: {'type', 'count'}}, 'messages', 'duration_s', 'bytes'}."""
    handle, reader, _ = _open_reader(path)
    with handle:
        summary = _summary(reader)
    if summary is None or summary.statistics is None:
        raise RecordingError(f'{path}: no summary (was the recording closed?)')
    stats = summary.statistics
    topics = {channel.topic: {'type': summary.schemas[channel.schema_id].name,
                              'count': int(stats.channel_message_counts.get(cid, 0))}
              for cid, channel in summary.channels.items()}
    return {'topics': topics, 'messages': int(stats.message_count),
            'duration_s': (stats.message_end_time - stats.message_start_time) * 1e-9,
            'bytes': Path(path).stat().st_size}


def format_summary(info: Mapping[str, Any]) -> list[str]:
    """Return lines like ``ros2 bag info``'s topic table."""
    lines = [f"messages: {info['messages']}, duration: {info['duration_s']:.1f} s, "
             f"size: {info['bytes'] / 1e6:.2f} MB"]
    for topic, item in sorted(info['topics'].items()):
        lines.append(f"  {topic:<28} {item['type']:<40} {item['count']:>7}")
    return lines
